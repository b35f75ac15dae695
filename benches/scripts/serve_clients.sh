#!/bin/bash
# The live view's cost to the pipeline (README, "Live view"): one input run to its end as fast as
# the pipeline goes, with `run`/`demo` or with `serve` and 0 / 1 / 10 clients (curl, reading
# everything). Prints the pipeline's own end-to-end fps. Alternate modes in rounds and compare
# within a round: a shared machine's speed drifts between runs.
#
#   benches/scripts/serve_clients.sh MODE [sim]
#   MODE: run | serve0 | serve1 | serve10 (4 camera, 3 BEV, 3 events) | page10 (10 camera, 10 events)
#   sim: the simulated urban scene (no model) instead of the street clip with YOLOX-Nano
#
# Needs target/release/traffic-net (cargo build --release -p traffic-net), curl and, for the
# street clip, ORT_DYLIB_PATH. The wait for the end polls twice a second: polling faster (a grep
# per 10 ms) took a tenth of a core from the pipeline and was the whole of an earlier "loss".
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=target/release/traffic-net
mode=${1:?give run, serve0, serve1, serve10 or page10}
if [ "${2:-}" = sim ]; then
  run_args=(demo --scene urban-straight --frames 2700 --width 640 --height 360 --no-video)
  serve_args=(--demo-scene urban-straight --demo-size 640x360 --max-frames 2700)
else
  input=(--video ../shared/data/video/street_pole_640x352.mp4
    --calibration traffic-net/tests/data/street_pole_640x352.calib.json
    --model ../shared/models/yolox_nano.onnx)
  run_args=(run "${input[@]}" --no-video)
  serve_args=("${input[@]}")
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if [ "$mode" = run ]; then
  "$BIN" "${run_args[@]}" --out "$tmp/out" --quiet > "$tmp/log" 2>&1
  echo "run $(grep -o '[0-9.]* fps' "$tmp/log" | head -1)"
  exit
fi
"$BIN" serve "${serve_args[@]}" --no-pace --no-video --out "$tmp/out" --listen 127.0.0.1:0 > "$tmp/log" 2>&1 &
pid=$!
until grep -q listening "$tmp/log"; do sleep 0.05; done
addr=$(grep -o '127.0.0.1:[0-9]*' "$tmp/log" | head -1)
case $mode in
  serve0) paths=() ;;
  serve1) paths=(stream.mjpg) ;;
  serve10) paths=(stream.mjpg bev.mjpg api/events stream.mjpg bev.mjpg api/events stream.mjpg bev.mjpg api/events stream.mjpg) ;;
  page10) paths=(); for _ in $(seq 10); do paths+=(stream.mjpg api/events); done ;;
  *) echo "unknown mode $mode" >&2; kill "$pid"; exit 2 ;;
esac
clients=()
for p in "${paths[@]}"; do
  curl -s -N -o /dev/null "http://$addr/$p" &
  clients+=($!)
done
until grep -q "video ended" "$tmp/log"; do sleep 0.5; done
kill -TERM "$pid"
wait "$pid" || true
for c in "${clients[@]}"; do kill "$c" 2>/dev/null || true; done
echo "$mode $(grep -o '[0-9.]* fps end' "$tmp/log" | head -1)"
