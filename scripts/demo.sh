#!/usr/bin/env bash
# `make demo`: the main job -- the E1 closed loop with the proposed controller (PyBullet
# robot, Sionna RT channel atlas built once and cached, shipped C-JEPA + W-JEPA, predictive
# uplink scheduling), the always-transmit / DQN / PID references on the same seed, then
# the report over those runs. Also the scene map and the representations of the lap's CSI.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-demo_out}"
mkdir -p "$out"
RFWM=.venv/bin/rfwm
$RFWM warmup   # every numba kernel compiled and cached once (seconds when the cache is warm)
$RFWM scene --scenario E1 --plot "$out/scene.png" -o "$out/scene.json"
for c in proposed always dqn pid; do
  $RFWM closed-loop --scenario E1 --controller "$c" --seed 0 -o "$out/runs/e1/${c}_s0"
done
$RFWM report "$out/runs" -o "$out/report"
$RFWM channel --scenario E1 -o "$out/csi.npz" --plot "$out/channel.png"
$RFWM spectrogram "$out/csi.npz" -o "$out/spectrogram.npy" --window-length 128 --segment-length 64 --stride 4 --plot "$out/spectrogram.png"
$RFWM persistence-image "$out/csi.npz" -o "$out/pi.npy" --window-length 128 --dim 10 --homology 0,1 --stride 4 --plot "$out/pi.png"
echo "demo: report in $out/report/report.md; runs (metrics.json, trace.csv, trajectory.png, power.png) in $out/runs/;"
echo "      scene.png, channel.png, spectrogram.png, pi.png beside them"
