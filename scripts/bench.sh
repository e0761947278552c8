#!/usr/bin/env bash
# Benchmarks groco's core kernels side by side with their numpy references (tools/ref/) on this
# machine and prints the speed-up ratios. Usage: bash scripts/bench.sh  (the reference samples in data/)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${GROCO_SHARED_DATA:-data}
CALIB="$DATA/kitti_raw/2011_09_26"
VELO="$DATA/kitti_object_000114/000114.bin"
bash scripts/setup.sh --python-ref >/dev/null
cargo build --release -q -p groco-cli
G=target/release/groco
PY=.venv/bin/python
last() { tail -n 1 | sed 's/^median_ms=//'; }
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.2fx", a / b }'; }
echo "machine: $(nproc) cores; numpy $($PY -c 'import numpy; print(numpy.__version__)')"
printf '| kernel | numpy ms | groco ms | speed-up |\n|---|---|---|---|\n'
for threads in 1 0; do
  targs=(); label="all cores"
  if [ "$threads" = 1 ]; then targs=(--threads 1); label="1 thread"; fi
  py=$($PY tools/ref/groco_ground.py --calib "$CALIB" --width 640 --height 192 --iters 200 | last)
  rs=$($G bench ground --calib "$CALIB" --width 640 --height 192 --iters 200 "${targs[@]}" | last)
  printf '| ground prior 640x192 (%s) | %s | %s | %s |\n' "$label" "$py" "$rs" "$(ratio "$py" "$rs")"
  py=$($PY tools/ref/groco_ground.py --calib "$CALIB" --width 1242 --height 375 --iters 100 | last)
  rs=$($G bench ground --calib "$CALIB" --width 1242 --height 375 --iters 100 "${targs[@]}" | last)
  printf '| ground prior 1242x375 (%s) | %s | %s | %s |\n' "$label" "$py" "$rs" "$(ratio "$py" "$rs")"
done
py=$($PY tools/ref/md2_gt.py --calib "$CALIB" --velo "$VELO" --iters 50 | last)
rs=$($G bench gt --calib "$CALIB" --velo "$VELO" --iters 50 | last)
printf '| velodyne -> depth 1242x375, monodepth2 mode, incl. reading calib + scan | %s | %s | %s |\n' "$py" "$rs" "$(ratio "$py" "$rs")"
py=$($PY tools/ref/md2_gt.py --calib "$CALIB" --velo "$VELO" --iters 50 --compute-only | last)
rs=$($G bench gt --calib "$CALIB" --velo "$VELO" --iters 50 --projection-only | last)
printf '| velodyne -> depth, projection only (files read once) | %s | %s | %s |\n' "$py" "$rs" "$(ratio "$py" "$rs")"
# Full training steps (depth + pose forward, 4-scale warps, losses, backward, Adam) on synthetic
# tensors vs the same step in PyTorch (tools/ref/train_step_ref.py), one after the other, 2 threads
# (set GROCO_BENCH_THREADS to change). The ratio is PyTorch time / groco time (> 1: groco faster).
T=${GROCO_BENCH_THREADS:-2}
echo
echo "training step, resnet18 GroCo, $T threads; torch $($PY -c 'import torch; print(torch.__version__)')"
# groco trains channels-last on the CPU; the last column is PyTorch with the same layout.
printf '| training step | PyTorch ms | groco ms | speed-up | PyTorch channels-last ms | speed-up vs it |\n|---|---|---|---|---|---|\n'
for cfg in "4 96 320 10" "1 192 640 5"; do
  read -r b h w n <<<"$cfg"
  sargs=(--encoder resnet18 --batch "$b" --height "$h" --width "$w" --iters "$n" --warmup 2 --threads "$T")
  py=$($PY tools/ref/train_step_ref.py "${sargs[@]}" | last)
  rs=$($G bench train-step "${sargs[@]}" | last)
  pc=$($PY tools/ref/train_step_ref.py "${sargs[@]}" --channels-last | last)
  printf '| batch %s, %sx%s | %s | %s | %s | %s | %s |\n' "$b" "$h" "$w" "$py" "$rs" "$(ratio "$py" "$rs")" "$pc" "$(ratio "$pc" "$rs")"
done
# End-to-end training (loading + augmentation + step) on a synthetic world: groco's trainer
# (`groco bench train`, configs/bench.toml) vs a Monodepth2-style PyTorch DataLoader feeding the same
# step (tools/ref/train_e2e_ref.py), 2 loader workers each. The world is generated once, into
# GROCO_BENCH_WORLD (default target/bench_world; 10 KITTI-size drives of 60 frames).
WORLD=${GROCO_BENCH_WORLD:-target/bench_world}
[ -f "$WORLD/splits/train_files.txt" ] || $G synth --out "$WORLD" --drives 10 --frames 60 --seed 3 --force >/dev/null
echo
echo "end-to-end training, resnet18 GroCo, batch 4, 96x320, $T threads, 2 loader workers"
printf '| end-to-end training | PyTorch ms/step | groco ms/step | speed-up | PyTorch channels-last ms/step | speed-up vs it |\n|---|---|---|---|---|---|\n'
pargs=(--data "$WORLD" --batch 4 --height 96 --width 320 --steps 35 --warmup 5 --threads "$T" --workers 2)
py=$($PY tools/ref/train_e2e_ref.py "${pargs[@]}" | last)
pc=$($PY tools/ref/train_e2e_ref.py "${pargs[@]}" --channels-last | last)
eargs=(bench train --config configs/bench.toml --data "$WORLD" --steps 35 --threads "$T")
rs=$($G "${eargs[@]}" 2>/dev/null | last)
nc=$($G "${eargs[@]}" --no-cache 2>/dev/null | last)
printf '| batch 4, 96x320 | %s | %s | %s | %s | %s |\n' "$py" "$rs" "$(ratio "$py" "$rs")" "$pc" "$(ratio "$pc" "$rs")"
printf '| same, groco decoding every frame (--no-cache) | %s | %s | %s | %s | %s |\n' "$py" "$nc" "$(ratio "$py" "$nc")" "$pc" "$(ratio "$pc" "$nc")"
# Inference (depth network + fusion with the ground prior + clip, eval mode, no grad) at 192x640
# vs the same network in PyTorch (tools/ref/infer_ref.py, inference_mode), 2 threads.
echo
echo "inference, GroCo depth network, 192x640, $T threads"
printf '| inference | PyTorch ms | groco ms | speed-up | groco without packed convolutions (--no-prepack) |\n|---|---|---|---|---|\n'
for cfg in "resnet18 1 20" "resnet18 8 8" "resnet50 1 20" "resnet50 8 6"; do
  read -r e b n <<<"$cfg"
  iargs=(--encoder "$e" --batch "$b" --height 192 --width 640 --iters "$n" --warmup 2 --threads "$T")
  py=$($PY tools/ref/infer_ref.py "${iargs[@]}" | last)
  rs=$($G bench infer "${iargs[@]}" | last)
  np=$($G bench infer "${iargs[@]}" --no-prepack | last)
  printf '| %s, batch %s | %s | %s | %s | %s (%s) |\n' "$e" "$b" "$py" "$rs" "$(ratio "$py" "$rs")" "$np" "$(ratio "$py" "$np")"
done
