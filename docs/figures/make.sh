#!/usr/bin/env bash
# Regenerates the figures of the README and docs from the tool itself (run from the repository root).
set -euo pipefail
out=$(mktemp -d)
offroad-mpc run -q --output "$out/run"
cp "$out/run/comparison.png" "$out/run/optimum.png" "$out/run/economic_mpc.png" "$out/run/mpc_voltage.png" docs/figures/
offroad-mpc horizon -q --terrain ditch:0,9.75 --output "$out/horizon"
cp "$out/horizon/horizon.png" docs/figures/horizon_0_9.75.png
offroad-mpc run -q --rig rig-47-13 --output "$out/rig" --scheme pid_voltage_tuned --scheme economic_mpc --scheme open_loop_voltage
cp "$out/rig/comparison.png" docs/figures/rig_47_13.png
echo "figures written to docs/figures"
