#!/usr/bin/env bash
# Installs `groco` as a tool: PREFIX/bin/groco, the libtorch libraries it loads under
# PREFIX/lib/groco/, the reference data samples under PREFIX/share/groco/data. The binary finds its
# libraries through an $ORIGIN-relative RUNPATH ($ORIGIN/../lib/groco/torch/lib), so the prefix can
# be moved and the checkout deleted afterwards (docs/deploy.md).
#
#   bash scripts/install.sh [PREFIX]                 # default PREFIX: ~/.local
#   bash scripts/install.sh --binary FILE [PREFIX]   # install an already-built groco (no setup, no build)
#   bash scripts/install.sh --no-data [PREFIX]       # without the data samples (about 11 MB)
#   bash scripts/install.sh --cpu-only [PREFIX]      # without libtorch's CUDA backend (about 430 MB in all)
#   bash scripts/install.sh --cuda [PREFIX]          # the CUDA backend is required (an error if missing)
#
# Without --binary: scripts/setup.sh (libtorch), then `cargo build --release -p groco-cli`.
# GROCO_CUDA=1 (as for setup.sh) installs torch's CUDA libraries into .venv first. By default the
# CUDA backend (libtorch_cuda.so, cuBLAS, cuDNN, ...; several GB) is installed when it and all its
# libraries are present in the checkout's libtorch, and left out with a message otherwise.
# Only the libraries groco loads are copied (ldd's closure), not the whole torch wheel.
# Writes nothing outside PREFIX (but for the build, in the checkout's target/).
# Needs: bash, python3 (the RUNPATH rewrite, scripts/set_origin_runpath.py), ldd, coreutils.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
log() { echo "[install] $*"; }
die() { echo "[install] ERROR: $*" >&2; exit 1; }

BINARY=""
DATA=1
CUDA=auto
PREFIX=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --binary) [[ $# -ge 2 && -n "$2" ]] || die "--binary needs a file"; BINARY="$2"; shift 2 ;;
        --no-data) DATA=0; shift ;;
        --cpu-only) [[ "$CUDA" != yes ]] || die "--cpu-only and --cuda contradict each other"; CUDA=no; shift ;;
        --cuda) [[ "$CUDA" != no ]] || die "--cpu-only and --cuda contradict each other"; CUDA=yes; shift ;;
        -h|--help) sed -n '2,19p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) die "unknown option '$1' (known: --binary FILE, --no-data, --cpu-only, --cuda; see --help)" ;;
        *) [[ -z "$PREFIX" ]] || die "two prefixes given: '$PREFIX' and '$1'"; PREFIX="$1"; shift ;;
    esac
done
if [[ -z "$PREFIX" ]]; then
    [[ -n "${HOME:-}" ]] || die "HOME is not set: give a PREFIX"
    PREFIX="$HOME/.local"
fi
command -v python3 >/dev/null 2>&1 || die "python3 not found (needed to rewrite the RUNPATH)"
command -v ldd >/dev/null 2>&1 || die "ldd not found (Debian/Ubuntu: it is in libc-bin)"
if [[ -n "$BINARY" ]]; then
    [[ -e "$BINARY" ]] || die "--binary $BINARY: no such file"
    [[ -f "$BINARY" && -x "$BINARY" ]] || die "--binary $BINARY: not an executable file"
fi
[[ -e "$ROOT/.libtorch/lib" ]] || die "$ROOT/.libtorch/lib not found: run scripts/setup.sh first"

if [[ -z "$BINARY" ]]; then
    bash "$ROOT/scripts/setup.sh"
    log "cargo build --release -p groco-cli"
    (cd "$ROOT" && cargo build --release -p groco-cli)
    target="${CARGO_TARGET_DIR:-$ROOT/target}"
    [[ "$target" == /* ]] || target="$ROOT/$target"
    BINARY="$target/release/groco"
    [[ -f "$BINARY" && -x "$BINARY" ]] || die "the build made no $BINARY"
fi
runpath="$(python3 "$ROOT/scripts/set_origin_runpath.py" --print "$BINARY")" \
    || die "$BINARY: cannot read its RUNPATH (above); is it groco's binary?"
[[ ":$runpath:" == *':$ORIGIN/../lib/groco/torch/lib:'* ]] \
    || die "$BINARY: RUNPATH '$runpath' lacks \$ORIGIN/../lib/groco/torch/lib (built before crates/groco-cli/build.rs set it? rebuild)"
TORCH="$(cd "$ROOT/.libtorch" && pwd -P)"
# The directory holding torch/ and the wheels it loads libraries from (nvidia/*, *.libs).
SITE="$(dirname "$TORCH")"

# The prefix's absolute path, its existing part's links resolved, checked before it is created.
PREFIX="$(realpath -m -- "$PREFIX")" || die "cannot resolve the prefix '$PREFIX'"
case "$PREFIX/" in
    "$ROOT/data/"*) die "PREFIX $PREFIX is inside $ROOT/data, which is copied into it" ;;
    "$SITE/"*) die "PREFIX $PREFIX is inside the libtorch it copies from ($SITE)" ;;
esac
mkdir -p "$PREFIX" || die "cannot create $PREFIX"
# Marks the directories this script made, so that it only ever replaces its own.
MARK=".installed-by-groco"
for d in "$PREFIX/lib/groco" "$PREFIX/share/groco/data"; do
    if [[ -e "$d" && ! -e "$d/$MARK" ]]; then
        die "$d exists and was not made by scripts/install.sh (no $MARK in it): move it away or choose another PREFIX"
    fi
done

# Where a bundled library goes under PREFIX/lib/groco (its place relative to the torch wheel's
# site dir, so the libraries' own $ORIGIN/../../nvidia/... rpaths keep working); empty for a
# system library (libc, libstdc++, ...), which is left to the target machine.
dest_of() {
    local real="$1"
    case "$real" in
        "$TORCH"/lib/*) echo "torch/lib/${real#"$TORCH"/lib/}" ;;
        "$SITE"/nvidia/*|"$SITE"/*.libs/*) echo "${real#"$SITE"/}" ;;
        *) echo "" ;;
    esac
}

# The NVIDIA driver's libraries: the target machine's (the NVIDIA Container Toolkit mounts them into
# a container), never bundled, and absent on a build machine without a GPU.
DRIVER_LIBS='^[[:space:]]*(libcuda\.so|libnvidia-[^[:space:]]*\.so)'

# The libraries `ldd FILE` resolves (transitively), one path a line; fails on "not found" (but for
# the driver's libraries, which are left to the target machine).
resolved_libs() {
    local out missing
    out="$(env -u LD_LIBRARY_PATH ldd "$1" 2>&1)" || { echo "ldd $1 failed: $out" >&2; return 1; }
    missing="$(grep 'not found' <<<"$out" | grep -Ev "$DRIVER_LIBS" || true)"
    if [[ -n "$missing" ]]; then
        echo "$missing" >&2
        return 1
    fi
    awk '$2 == "=>" && $3 ~ /^\// { print $3 }' <<<"$out"
}

STAGE="$PREFIX/lib/.groco.partial-$$"
OLD="$PREFIX/lib/.groco.old-$$"
mkdir -p "$STAGE"
cleanup() {
    rm -rf "$STAGE" "$STAGE.cuda-check" "$PREFIX/bin/.groco.partial-$$" "$PREFIX/share/groco/.data.partial-$$"
    # A failure between the two renames below: the previous installation goes back.
    if [[ -e "$OLD" && ! -e "$PREFIX/lib/groco" ]]; then mv "$OLD" "$PREFIX/lib/groco"; fi
}
trap cleanup EXIT

declare -A COPIED=()
# copy_lib PATH: the library ldd resolved at PATH, into the stage at its dest_of place under the
# name it was found by (the directory's symlinks resolved, not the file's: a soname link keeps its
# name), once.
copy_lib() {
    local p="$1" dir dest
    dir="$(cd "$(dirname "$p")" && pwd -P)" || die "cannot resolve the directory of $p"
    dest="$(dest_of "$dir/$(basename "$p")")"
    [[ -n "$dest" && -z "${COPIED[$dest]:-}" ]] || return 0
    mkdir -p "$STAGE/$(dirname "$dest")"
    cp -L "$p" "$STAGE/$dest" || die "copying $p"
    COPIED[$dest]=1
}

libs="$(resolved_libs "$BINARY")" || die "$BINARY: some libraries are not found (above); run scripts/setup.sh"
while read -r path; do
    if [[ -n "$path" ]]; then copy_lib "$path"; fi
done <<<"$libs"

# The CUDA backend: groco dlopens libtorch_cuda.so for --device cuda (it is not a link-time
# dependency), and libtorch_cuda dlopens libcaffe2_nvrtc.so and libtorch_cuda_linalg.so when it
# needs them. The nvidia/*/lib directories they use are copied whole (cuDNN and NVRTC dlopen
# siblings that ldd does not list).
CUDA_NOTE="CPU only"
if [[ "$CUDA" == no ]]; then
    CUDA_NOTE="CPU only (--cpu-only)"
elif [[ ! -f "$TORCH/lib/libtorch_cuda.so" ]]; then
    [[ "$CUDA" != yes ]] || die "--cuda: $TORCH/lib has no libtorch_cuda.so (a CPU-only libtorch)"
    log "CUDA backend not installed: $TORCH/lib has no libtorch_cuda.so (a CPU-only libtorch)"
else
    cuda_ok=1
    cuda_all=""
    for lib in libtorch_cuda.so libcaffe2_nvrtc.so libtorch_cuda_linalg.so; do
        [[ -f "$TORCH/lib/$lib" ]] || continue
        if more="$(resolved_libs "$TORCH/lib/$lib" 2>>"$STAGE.cuda-check")"; then
            cuda_all+="$TORCH/lib/$lib"$'\n'"$more"$'\n'
        else
            cuda_ok=0
        fi
    done
    if [[ "$cuda_ok" == 1 ]]; then
        while read -r path; do
            [[ -n "$path" ]] || continue
            copy_lib "$path"
            dir="$(cd "$(dirname "$path")" && pwd -P)"
            if [[ "$(dest_of "$dir/x")" == nvidia/* ]]; then
                for sib in "$dir"/*.so*; do if [[ -f "$sib" ]]; then copy_lib "$sib"; fi; done
            fi
        done <<<"$cuda_all"
        CUDA_NOTE="with the CUDA backend"
    else
        missing="$(sed -n 's/^[[:space:]]*\([^[:space:]]*\) => not found.*/\1/p' "$STAGE.cuda-check" | sort -u | tr '\n' ' ')"
        msg="libtorch's CUDA libraries are missing (${missing% }); GROCO_CUDA=1 bash scripts/setup.sh installs them"
        [[ "$CUDA" != yes ]] || die "--cuda: $msg"
        log "CUDA backend not installed: $msg"
    fi
fi
rm -f "$STAGE.cuda-check"
touch "$STAGE/$MARK"

mkdir -p "$PREFIX/bin"
cp "$BINARY" "$PREFIX/bin/.groco.partial-$$"
new_runpath="$(python3 "$ROOT/scripts/set_origin_runpath.py" "$PREFIX/bin/.groco.partial-$$")" \
    || die "rewriting the RUNPATH of the installed binary failed (above)"
chmod 0755 "$PREFIX/bin/.groco.partial-$$"

if [[ "$DATA" == 1 ]]; then
    share="$PREFIX/share/groco"
    mkdir -p "$share"
    cp -R "$ROOT/data" "$share/.data.partial-$$" || die "copying $ROOT/data"
    touch "$share/.data.partial-$$/$MARK"
fi

# Everything is staged: the libraries, the data, then the binary, each replaced whole by a rename.
if [[ -e "$PREFIX/lib/groco" ]]; then mv "$PREFIX/lib/groco" "$OLD"; fi
mv "$STAGE" "$PREFIX/lib/groco"
rm -rf "$OLD"
if [[ "$DATA" == 1 ]]; then
    rm -rf "$share/data"
    mv "$share/.data.partial-$$" "$share/data"
fi
mv -f "$PREFIX/bin/.groco.partial-$$" "$PREFIX/bin/groco"

# Every bundled library must now resolve inside PREFIX, none from the checkout or its torch.
outside_of_prefix() {  # outside_of_prefix FILE...: the resolved libraries that break independence
    local f path real
    for f in "$@"; do
        resolved_libs "$f" || die "the installed $f misses libraries (above)"
    done | sort -u | while read -r path; do
        real="$(readlink -f "$path")"
        case "$real" in
            "$PREFIX"/*) ;;
            "$SITE"/*|"$ROOT"/*) echo "$path" ;;
            *) if grep -qE '/lib(torch|c10|gomp|cud|cupti|nvrtc|nccl|nvshmem)[^/]*$' <<<"$real"; then echo "$path"; fi ;;
        esac
    done
}
installed=("$PREFIX/bin/groco")
if [[ -f "$PREFIX/lib/groco/torch/lib/libtorch_cuda.so" ]]; then installed+=("$PREFIX/lib/groco/torch/lib/libtorch_cuda.so"); fi
outside="$(outside_of_prefix "${installed[@]}")"
[[ -z "$outside" ]] || die "the installed groco loads libraries from outside $PREFIX: $outside"
env -u LD_LIBRARY_PATH "$PREFIX/bin/groco" --version >/dev/null || die "the installed $PREFIX/bin/groco does not run"
trap - EXIT

size="$(du -sh "$PREFIX/lib/groco" | cut -f1)"
log "installed $PREFIX/bin/groco (RUNPATH $new_runpath), ${#COPIED[@]} libraries in $PREFIX/lib/groco ($size, $CUDA_NOTE)"
if [[ "$DATA" == 1 ]]; then log "reference data samples in $PREFIX/share/groco/data"; fi
case ":$PATH:" in
    *":$PREFIX/bin:"*) ;;
    *) log "add $PREFIX/bin to PATH to run 'groco' as a command (export PATH=\"$PREFIX/bin:\$PATH\")" ;;
esac
