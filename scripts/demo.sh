#!/usr/bin/env bash
# `make demo`: generate a CSI example and build its spectrogram and persistence images.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-demo_out}"
mkdir -p "$out"
RFWM=.venv/bin/rfwm
$RFWM example-csi -o "$out/csi.npz" --steps 600 --seed 0
$RFWM spectrogram "$out/csi.npz" -o "$out/spectrogram.npy" --window-length 128 --segment-length 64 --plot "$out/spectrogram.png"
$RFWM persistence-image "$out/csi.npz" -o "$out/pi.npy" --window-length 128 --dim 10 --homology 0,1 --plot "$out/pi.png"
echo "demo: outputs in $out/ (spectrogram.png, pi.png, *.json configs)"
