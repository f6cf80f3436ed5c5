#!/usr/bin/env bash
# Regenerates bags/synthetic_room_loop (deterministic from the seed): 300 frames, 320x240, Kinect-like noise.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
.venv/bin/loopy-generate "$tmp/seq" --frames 300 --width 320 --height 240 --fps 30 --seed 0
rm -rf bags/synthetic_room_loop
.venv/bin/loopy-bag convert "$tmp/seq" bags/synthetic_room_loop --compressed --color-format jpeg --jpeg-quality 90
cp "$tmp/seq/intrinsics.yaml" "$tmp/seq/scene.yaml" bags/synthetic_room_loop/
.venv/bin/loopy-bag info bags/synthetic_room_loop
