#!/usr/bin/env bash
# The main job on a fresh machine: installs libtorch if needed, builds groco (release) and runs
# `groco demo`: the shared KITTI sample check, then GroCo and the monodepth2 baseline trained and
# evaluated on a synthetic world within ~25 minutes (report in out/demo/report.md).
#   bash scripts/demo.sh [groco demo options, e.g. --out out/demo]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
echo "[demo] cargo build --release -p groco-cli"
cargo build --release -q -p groco-cli
exec target/release/groco demo "$@"
