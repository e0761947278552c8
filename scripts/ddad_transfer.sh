#!/usr/bin/env bash
# The DDAD camera-transfer experiment (paper Table 3) in one command: export the front camera of
# DDAD's train scenes in KITTI layout, train GroCo on it (configs/ddad.toml), and evaluate on the
# val scenes' front, front-left, front-right and back cameras (Table 5 layout).
#   bash scripts/ddad_transfer.sh /path/to/DDAD [OUT_DIR] [extra groco train options, e.g. --device cuda]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
DDAD=${1:?usage: bash scripts/ddad_transfer.sh /path/to/DDAD [OUT_DIR] [groco train options]}
OUT=${2:-out/ddad_transfer}
shift $(( $# >= 2 ? 2 : 1 ))
bash scripts/setup.sh
cargo build --release -q -p groco-cli
G=target/release/groco
$G ddad-export --data "$DDAD" --out "$OUT/front_train" --split 0 --train-cameras 01 --test-cameras "" --force
$G train --config configs/ddad.toml --data "$OUT/front_train" --split-dir "$OUT/front_train/splits" --out "$OUT/run" "$@"
$G eval --weights "$OUT/run" --dataset ddad --data "$DDAD" --split 1 --cameras 01,05,06,09 --json "$OUT/transfer.json"
