#!/usr/bin/env bash
# Data-parallel training speed on this machine, groco next to PyTorch DDP (tools/ref/train_ddp_ref.py):
# 1 process x 2 threads vs 2 ranks x 1 thread (Gloo on 127.0.0.1), end to end (loading, augmentation,
# step, all-reduce), ResNet-18 GroCo, batch 4 per rank, 96x320, and the all-reduce alone for the
# ResNet-18 and ResNet-50 GroCo gradients. Usage: bash scripts/bench_distributed.sh
# Environment: GROCO_BENCH_WORLD (default target/bench_world: 10 KITTI-size drives x 60 frames, seed 3,
# the world of scripts/bench.sh), STEPS (default 25, the first 5 untimed), ROUNDS (default 3).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --python-ref >/dev/null
cargo build --release -q -p groco-cli
G=target/release/groco
PY=.venv/bin/python
WORLD=${GROCO_BENCH_WORLD:-target/bench_world}
STEPS=${STEPS:-25}
[ -f "$WORLD/splits/train_files.txt" ] || $G synth --out "$WORLD" --drives 10 --frames 60 --seed 3 --force >/dev/null
J=$(mktemp -d)
trap 'rm -rf "$J"' EXIT
ROUNDS=${ROUNDS:-3}
# The median over ROUNDS interleaved rounds of each run's value: this machine's speed drifts.
med() { $PY -c "import json,sys,statistics as s; print('%.3f' % s.median(json.load(open(f))[sys.argv[1]] for f in sys.argv[2:]))" "$@"; }
echo "machine: $(nproc) cores; torch $($PY -c 'import torch; print(torch.__version__)'); $ROUNDS rounds"
gargs=(bench train --config configs/bench.toml --data "$WORLD" --steps "$STEPS")
pargs=(--data "$WORLD" --batch 4 --height 96 --width 320 --steps "$STEPS" --warmup 5)
for r in $(seq "$ROUNDS"); do
  $G "${gargs[@]}" --threads 2 --workers 2 --json "$J/g1_$r.json" >/dev/null 2>&1
  $G "${gargs[@]}" --threads 1 --workers 1 --nproc-per-node 2 --json "$J/g2_$r.json" >/dev/null 2>&1
  $PY tools/ref/train_ddp_ref.py "${pargs[@]}" --threads 2 --workers 2 --json "$J/p1_$r.json" >/dev/null 2>&1
  $PY -m torch.distributed.run --nproc-per-node 2 tools/ref/train_ddp_ref.py "${pargs[@]}" --threads 1 --workers 1 \
    --json "$J/p2_$r.json" >/dev/null 2>&1
  echo "round $r, examples/s: groco $(med examples_per_s "$J/g1_$r.json") / $(med examples_per_s_all_ranks "$J/g2_$r.json"), \
PyTorch $(med examples_per_s "$J/p1_$r.json") / $(med examples_per_s "$J/p2_$r.json") (1 process / 2 ranks)"
done
g1=$(med examples_per_s "$J"/g1_*.json); g2=$(med examples_per_s_all_ranks "$J"/g2_*.json)
p1=$(med examples_per_s "$J"/p1_*.json); p2=$(med examples_per_s "$J"/p2_*.json)
gs1=$(med median_step_ms "$J"/g1_*.json); gs2=$(med median_step_ms "$J"/g2_*.json)
ps1=$(med median_ms "$J"/p1_*.json); ps2=$(med median_ms "$J"/p2_*.json)
gc=$(med median_comm_ms "$J"/g2_*.json); pc=$(med allreduce_ms "$J"/p2_*.json)
echo
echo "end-to-end training, resnet18 GroCo, batch 4 per rank, 96x320, $STEPS steps (5 untimed), medians of $ROUNDS rounds"
printf '| runtime | 1 process x 2 threads: ms/step, examples/s | 2 ranks x 1 thread: ms/step, examples/s | collectives ms/step | scaling (2 ranks / 1 process) |\n|---|---|---|---|---|\n'
printf '| PyTorch DDP (gloo) | %s, %s | %s, %s | %s | %s |\n' "$ps1" "$p1" "$ps2" "$p2" "$pc" "$(awk -v a="$p2" -v b="$p1" 'BEGIN{printf "%.2fx", a/b}')"
printf '| groco | %s, %s | %s, %s | %s | %s |\n' "$gs1" "$g1" "$gs2" "$g2" "$gc" "$(awk -v a="$g2" -v b="$g1" 'BEGIN{printf "%.2fx", a/b}')"
echo
echo "all-reduce of one step's gradients (depth + pose networks), 2 ranks on 127.0.0.1"
for e in resnet18 resnet50; do
  $G bench allreduce --encoder "$e" --iters 20 | head -n 2
done
