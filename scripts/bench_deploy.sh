#!/usr/bin/env bash
# docs/deploy.md's latency table: batch-1 inference of the GroCo depth network (with fusion) in
# groco, in the exported ONNX model under tract and ONNX Runtime, and in PyTorch, side by side on
# this machine. Run on an otherwise idle machine (timings are medians of ITERS runs):
#   bash scripts/bench_deploy.sh [OUT_DIR]        # default out/bench_deploy; ITERS=20 by default
# Needs .venv with numpy + onnxruntime (`.venv/bin/pip install numpy onnx onnxruntime`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT=${1:-out/bench_deploy}
ITERS=${ITERS:-20}
PY=.venv/bin/python
bash scripts/setup.sh >/dev/null
cargo build --release -q -p groco-cli --bins --example onnx_latency
G=target/release/groco
mkdir -p "$OUT"
[ -f "$OUT/world/extrinsics.json" ] || "$G" synth --out "$OUT/world" --drives 2 --frames 6 --width 640 --height 192 --force >/dev/null
: > "$OUT/results.jsonl"
for enc in resnet18 resnet50; do
  for size in 96x320 192x640; do
    h=${size%x*}; w=${size#*x}
    run="$OUT/run_${enc}_${size}"
    if [ ! -f "$run/weights.safetensors" ]; then
      sed -e "s/^encoder = .*/encoder = \"$enc\"/" -e 's/^width_mult = .*/width_mult = 1.0/' \
          -e "s/^height = .*/height = $h/" -e "s/^width = .*/width = $w/" -e 's/^max_steps = .*/max_steps = 1/' \
          configs/overfit.toml > "$OUT/${enc}_${size}.toml"
      "$G" train --config "$OUT/${enc}_${size}.toml" --data "$OUT/world" --out "$run" >/dev/null 2>&1
    fi
    "$G" export --weights "$run" --format onnx --out "$OUT/${enc}_${size}.onnx" --force >/dev/null
    for t in 1 2; do
      g=$("$G" bench infer --encoder "$enc" --height "$h" --width "$w" --iters "$ITERS" --warmup 3 --threads "$t" --json "$OUT/g.json" >/dev/null && "$PY" -c 'import json, sys; print(json.dumps(json.load(open(sys.argv[1]))))' "$OUT/g.json")
      p=$(OMP_NUM_THREADS=$t "$PY" tools/ref/infer_ref.py --encoder "$enc" --batch 1 --height "$h" --width "$w" --iters "$ITERS" --warmup 3 --threads "$t" | tail -1)
      o=$("$PY" tools/ref/latency_onnx.py "$OUT/${enc}_${size}.onnx" --threads "$t" --iters "$ITERS")
      tr='null'
      [ "$t" = 1 ] && tr=$(target/release/examples/onnx_latency "$OUT/${enc}_${size}.onnx" "$ITERS" 3)
      echo "{\"encoder\":\"$enc\",\"size\":\"$size\",\"threads\":$t,\"groco\":$g,\"pytorch\":\"$p\",\"onnxruntime\":$o,\"tract\":$tr}" | tee -a "$OUT/results.jsonl"
    done
  done
done
"$PY" - "$OUT/results.jsonl" <<'PYEOF'
import json, sys
print("| encoder | input | threads | groco ms | PyTorch ms | ONNX Runtime ms | tract ms | PyTorch / groco | ORT / groco |")
print("|---|---|---|---|---|---|---|---|---|")
for line in open(sys.argv[1]):
    r = json.loads(line)
    g = r["groco"]["median_ms"]; p = float(r["pytorch"].split("=")[1]); o = r["onnxruntime"]["median_ms"]
    t = r["tract"]["median_ms"] if r["tract"] else None
    ts = f"{t:.0f}" if t else "–"
    print(f"| {r['encoder']} | {r['size']} | {r['threads']} | {g:.0f} | {p:.0f} | {o:.0f} | {ts} | {p/g:.2f} | {o/g:.2f} |")
PYEOF
