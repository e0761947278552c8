#!/usr/bin/env bash
# Installs libtorch if needed (scripts/setup.sh) and runs the whole workspace's tests.
# With no arguments: `cargo test --workspace` (what .ci/run does). With arguments, they replace
# `--workspace`: `bash scripts/test.sh -p groco-nn` runs `cargo test -p groco-nn`.
# Profiles: root Cargo.toml ([profile.test] opt-level 1, dependencies at opt-level 2).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh

# LIBTORCH comes from .cargo/config.toml (<repo>/.libtorch); binaries get an rpath from the
# build.rs of groco-nn / groco-cli, so no LD_LIBRARY_PATH is needed.
if [[ $# -eq 0 ]]; then
    set -- --workspace
fi
echo "[test] cargo test $*"
cargo test "$@"
