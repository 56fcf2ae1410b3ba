#!/usr/bin/env bash
# `make demo`: the scene, its ray-traced uplink channel along one lap (Sionna RT atlas,
# built once and cached), the structured RF representations of that CSI, and one PID lap
# in the PyBullet world (camera video + trajectory).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-demo_out}"
mkdir -p "$out"
RFWM=.venv/bin/rfwm
$RFWM scene --scenario E1 --plot "$out/scene.png" -o "$out/scene.json"
$RFWM channel --scenario E1 -o "$out/csi.npz" --plot "$out/channel.png" --seed 0
$RFWM spectrogram "$out/csi.npz" -o "$out/spectrogram.npy" --window-length 128 --segment-length 64 --stride 4 --plot "$out/spectrogram.png"
$RFWM persistence-image "$out/csi.npz" -o "$out/pi.npy" --window-length 128 --dim 10 --homology 0,1 --stride 4 --plot "$out/pi.png"
$RFWM drive --scenario E1 --controller pid --video "$out/lap.gif" --plot "$out/lap.png" --seed 0
$RFWM eval-cjepa --episodes 1 --seed 7 -o "$out/cjepa_eval.json"   # the shipped C-JEPA drives a lap
$RFWM atlas info
echo "demo: outputs in $out/ (scene.png, channel.png, spectrogram.png, pi.png, lap.gif, lap.png, cjepa_eval.json, *.json configs)"
