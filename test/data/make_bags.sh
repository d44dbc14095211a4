#!/usr/bin/env bash
# Regenerates the recorded test bags in this folder with the synthetic renderer (see README.md).
# Usage: test/data/make_bags.sh [--with-demo]   (from anywhere; PYTHON=... picks the interpreter, default .venv)
# --with-demo also re-renders samples/demo, the 10 s recording that `make demo` replays (~2 min).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
py="${PYTHON:-$repo/.venv/bin/python}"
synth() { (cd "$here" && PYTHONPATH="$repo" "$py" -m blur_imu_ros.synth.cli "$@"); }
common=(--frames 12 --fps 30 --size 320x240 --overwrite)

# rotation-dominated handheld motion; its variants are the same recording (same seed and options)
synth sequence --out rotation --seed 101 --preset rotation --exposure 0.012 "${common[@]}"
synth sequence --out rotation_compressed --seed 101 --preset rotation --exposure 0.012 --compressed "${common[@]}"
synth sequence --out rotation_mono8 --seed 101 --preset rotation --exposure 0.012 --encoding mono8 "${common[@]}"
synth sequence --out rotation_mono8_mcap --seed 101 --preset rotation --exposure 0.012 --encoding mono8 \
    --storage mcap "${common[@]}"
synth sequence --out rotation_mono8.bag --seed 101 --preset rotation --exposure 0.012 --encoding mono8 \
    --storage ros1 "${common[@]}"
# translation-dominated, longer exposure, another scene
synth sequence --out translation --seed 7 --preset translation --exposure 0.020 "${common[@]}"
# near-static camera, short exposure, another scene
synth sequence --out static --seed 303 --preset static --exposure 0.006 "${common[@]}"
# the rotation recording through real cameras (rotation_compressed is their pinhole, global-shutter twin):
# a moderate barrel lens (camera_info plumb_bob D) and a rolling shutter read out in 30 ms
synth sequence --out distorted --seed 101 --preset rotation --exposure 0.012 --compressed \
    --lens plumb_bob=-0.15,0.02,0,0,0 "${common[@]}"
synth sequence --out rolling_shutter --seed 101 --preset rotation --exposure 0.012 --compressed \
    --readout-time 0.030 "${common[@]}"
# an RGB-D camera: mixed motion with its aligned depth (16UC1 mm), jpeg colour
synth sequence --out rgbd --seed 505 --preset mixed --exposure 0.010 --compressed --depth "${common[@]}"
du -sh "$here"

# the longer demo recording that `make demo` replays (10 s, jpeg like image_transport's compressed stream)
if [[ "${1:-}" == "--with-demo" ]]; then
    mkdir -p "$repo/samples"
    (cd "$repo/samples" && PYTHONPATH="$repo" "$py" -m blur_imu_ros.synth.cli sequence --out demo --seed 27 \
        --preset mixed --exposure 0.010 --frames 300 --fps 30 --size 320x240 --compressed --jpeg-quality 75 --overwrite)
    du -sh "$repo/samples/demo"
fi
