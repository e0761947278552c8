#!/usr/bin/env bash
# Trains groco's pretrain model (configs/pretrain.toml) on the randomised synthetic world:
# ~3 h on 2 CPU cores, minutes on a GPU. Re-run to resume after an interruption.
#   bash scripts/pretrain.sh [--device cuda] [other groco train options]
# Environment: WORLD (default out/pretrain_world), RUN (default out/pretrain).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
WORLD=${WORLD:-out/pretrain_world}
RUN=${RUN:-out/pretrain}
bash scripts/setup.sh
cargo build --release -q -p groco-cli
G=target/release/groco
if [ ! -f "$WORLD/extrinsics.json" ]; then
  "$G" synth --out "$WORLD" --style varied --drives 80 --frames 50 --width 640 --height 194 --seed 100 --force
fi
resume=()
if [ -f "$RUN/latest.json" ]; then
  resume=(--resume)
fi
"$G" train --config configs/pretrain.toml --data "$WORLD" --out "$RUN" "${resume[@]}" "$@"
"$G" transfer --weights "$RUN" --train-world "$WORLD" --out "$RUN/transfer"
