#!/usr/bin/env bash
# Idempotent installer for the libtorch that tch / torch-sys 0.26 build against.
#
#   bash scripts/setup.sh               # .venv + torch 2.13.0 (no deps) + .libtorch symlink
#   bash scripts/setup.sh --python-ref  # ... and numpy, pillow, torchvision for the tools/ref/ scripts
#
# Result: <repo>/.libtorch -> a libtorch 2.13.0 directory (with lib/ and include/).
# .cargo/config.toml sets LIBTORCH=<repo>/.libtorch, so plain `cargo build` works afterwards.
#
# Environment:
#   GROCO_LIBTORCH=/path/to/libtorch   use an existing libtorch 2.13.0 instead of pip's torch
#   GROCO_CUDA=1                       also install torch's CUDA libraries (cuBLAS, cuDNN, NCCL, ...;
#                                      several GB) so that --device cuda works on an NVIDIA machine
#   PYTHON=python3                     interpreter used to create .venv (default: python3)
#
# A second run, when everything is in place, only checks versions and takes a second or two.
set -euo pipefail

TORCH_VERSION="2.13.0"
TORCH_PKGS=("torch==${TORCH_VERSION}" "nvidia-cuda-runtime==13.0.96" "nvidia-cuda-cupti==13.0.85")

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
VPY="$VENV/bin/python"
LINK="$ROOT/.libtorch"

log() { echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }

PYTHON_REF=0
for arg in "$@"; do
    case "$arg" in
        --python-ref) PYTHON_REF=1 ;;
        -h|--help) sed -n '2,16p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument '$arg' (known: --python-ref)" ;;
    esac
done

# Installed version of a distribution in .venv, read from its metadata (does not import it);
# empty when not installed.
venv_dist_version() {
    "$VPY" - "$1" <<'EOF' 2>/dev/null || true
import sys
from importlib import metadata
try:
    print(metadata.version(sys.argv[1]))
except metadata.PackageNotFoundError:
    pass
EOF
}

ensure_venv() {
    if [[ -x "$VPY" ]] && "$VPY" -c 'import sys' >/dev/null 2>&1; then
        return 0
    fi
    local py="${PYTHON:-python3}"
    command -v "$py" >/dev/null 2>&1 || die "'$py' not found; install Python 3 or set PYTHON=/path/to/python3"
    if [[ -e "$VENV" ]]; then
        log "$VENV exists but its python does not run; recreating it"
        rm -rf "$VENV"
    fi
    log "creating virtualenv $VENV with $("$py" --version 2>&1)"
    "$py" -m venv "$VENV" || die "'$py -m venv' failed (Debian/Ubuntu: apt-get install python3-venv)"
}

pip_install() {
    log "pip install $*"
    "$VPY" -m pip install --disable-pip-version-check --no-input --no-cache-dir "$@"
}

# Reads a libtorch directory's version: its build-version file (official libtorch zips) or,
# for a Python wheel's torch/ directory, torch/version.py. Prints nothing when unknown.
libtorch_dir_version() {
    local dir="$1"
    if [[ -f "$dir/build-version" ]]; then
        head -n1 "$dir/build-version" | tr -d '[:space:]'
    elif [[ -f "$dir/version.py" ]]; then
        sed -n "s/^__version__ *= *['\"]\([^'\"]*\)['\"].*/\1/p" "$dir/version.py" | head -n1
    fi
}

# ln -sfn, but never replaces a real directory or file at .libtorch.
point_link_at() {
    local target="$1"
    if [[ -e "$LINK" && ! -L "$LINK" ]]; then
        die "$LINK exists and is not a symlink; move it away (or point GROCO_LIBTORCH at it)"
    fi
    if [[ -L "$LINK" && "$(readlink "$LINK")" == "$target" ]]; then
        log ".libtorch -> $target (unchanged)"
    else
        ln -sfn "$target" "$LINK"
        log ".libtorch -> $target"
    fi
}

check_libtorch_dir() {
    local dir="$1"
    [[ -d "$dir/lib" && -d "$dir/include" ]] || die "$dir has no lib/ and include/; not a libtorch directory"
    local v
    v="$(libtorch_dir_version "$dir")"
    if [[ -z "$v" ]]; then
        log "warning: could not read the libtorch version in $dir (no build-version or version.py); expecting ${TORCH_VERSION}"
    elif [[ "${v%%+*}" != "$TORCH_VERSION" ]]; then
        die "$dir is libtorch $v, tch 0.26 needs ${TORCH_VERSION}"
    else
        log "libtorch $v at $dir"
    fi
}

if [[ -n "${GROCO_LIBTORCH:-}" ]]; then
    dir="$(cd "$GROCO_LIBTORCH" 2>/dev/null && pwd -P)" || die "GROCO_LIBTORCH=$GROCO_LIBTORCH is not a directory"
    log "using GROCO_LIBTORCH=$dir (no pip install of torch)"
    check_libtorch_dir "$dir"
    point_link_at "$dir"
else
    ensure_venv
    have="$(venv_dist_version torch)"
    if [[ "${have%%+*}" == "$TORCH_VERSION" \
          && -n "$(venv_dist_version nvidia-cuda-runtime)" \
          && -n "$(venv_dist_version nvidia-cuda-cupti)" ]]; then
        log "torch $have already in .venv; skipping pip"
    else
        if [[ -n "$have" ]]; then
            log "torch $have in .venv, want ${TORCH_VERSION}; reinstalling"
        fi
        log "installing torch ${TORCH_VERSION} (about 1.2 GB, no dependencies) into .venv"
        pip_install --no-deps "${TORCH_PKGS[@]}"
    fi
    if [[ "${GROCO_CUDA:-0}" == 1 ]]; then
        # libtorch_cuda.so's own libraries, which `groco --device cuda` loads it with: torch's
        # declared dependencies (the nvidia-* wheels and friends), installed beside it.
        if [[ -n "$(venv_dist_version nvidia-cudnn-cu13)" && -n "$(venv_dist_version nvidia-cublas)" \
              && -n "$(venv_dist_version nvidia-nccl-cu13)" ]]; then
            log "torch's CUDA libraries already in .venv (GROCO_CUDA=1)"
        else
            log "GROCO_CUDA=1: installing torch ${TORCH_VERSION}'s CUDA libraries (several GB) into .venv"
            pip_install "torch==${TORCH_VERSION}"
        fi
    fi
    site="$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    [[ -d "$site/torch" ]] || die "torch not found in $site after install"
    check_libtorch_dir "$site/torch"
    # Relative link target when torch lives under the repo (keeps the checkout movable).
    target="$("$VPY" -c 'import os, sys; print(os.path.relpath(sys.argv[1], sys.argv[2]))' "$site/torch" "$ROOT")"
    [[ "$target" == ../* ]] && target="$site/torch"
    point_link_at "$target"
fi

if [[ "$PYTHON_REF" == 1 ]]; then
    ensure_venv
    # numpy for every tools/ref script; pillow + torchvision (the build matching torch 2.13.0,
    # without dependencies so torch stays as installed) for train_e2e_ref.py's Monodepth2 loader.
    for pkg in numpy pillow "torchvision==0.28.0"; do
        name="${pkg%%==*}"
        if [[ -n "$(venv_dist_version "$name")" ]]; then
            log "$name $(venv_dist_version "$name") already in .venv; skipping pip"
        elif [[ "$name" == torchvision ]]; then
            pip_install --no-deps "$pkg"
        else
            pip_install "$pkg"
        fi
    done
fi

log "done: LIBTORCH=$LINK (set for cargo by .cargo/config.toml)"
