#!/usr/bin/env bash
# A stand-in dash-cam recording for the README's "Your camera" walk-through: one drive of an unseen
# synthetic world (KITTI-like camera, another seed), seen through a distorting lens
# (examples/make_recording.rs), encoded as an mp4 at 10 fps, with a ROS camera_info YAML.
# Usage: bash scripts/example_recording.sh OUT_DIR   (needs ffmpeg; prints the mount flags)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:?usage: example_recording.sh OUT_DIR}"
GROCO="${GROCO:-$ROOT/target/release/groco}"
command -v ffmpeg >/dev/null || { echo "needs ffmpeg (apt-get install ffmpeg)" >&2; exit 1; }
mkdir -p "$OUT"
"$GROCO" synth --out "$OUT/world" --preset kitti --style varied --drives 1 --frames 80 \
    --width 640 --height 194 --seed 9100 --force
drive=$(ls -d "$OUT"/world/*/*_sync | head -1)
(cd "$ROOT" && cargo run -q --release -p groco-cli --example make_recording -- "$drive" "$OUT")
ffmpeg -loglevel error -y -framerate 10 -i "$OUT/frames/%06d.png" -c:v libx264 -pix_fmt yuv420p -crf 18 \
    "$OUT/recording.mp4"
echo "recording: $OUT/recording.mp4, calibration: $OUT/camera_info.yaml"
