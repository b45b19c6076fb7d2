#!/usr/bin/env bash
# Regenerates the figures of the README and docs from the tool itself (run from the repository root).
set -euo pipefail
out=$(mktemp -d)
offroad-mpc run -q --output "$out/run"
cp "$out/run/comparison.png" "$out/run/optimum.png" "$out/run/economic_mpc.png" "$out/run/mpc_voltage.png" docs/figures/
# the top of report.html, as Debian's Chromium draws it (apt-get install chromium)
/usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
    --disable-component-update --disable-sync --user-data-dir="$out/profile" --hide-scrollbars --window-size=1400,1750 \
    --virtual-time-budget=15000 --screenshot="$PWD/docs/figures/report.png" "file://$out/run/report.html" 2>/dev/null
offroad-mpc horizon -q --terrain ditch:0,9.75 --output "$out/horizon"
cp "$out/horizon/horizon.png" docs/figures/horizon_0_9.75.png
offroad-mpc run -q --rig rig-47-13 --output "$out/rig" --scheme pid_voltage_tuned --scheme economic_mpc --scheme open_loop_voltage
cp "$out/rig/comparison.png" docs/figures/rig_47_13.png
offroad-mpc run -q --terrain dem:jacksboro --duration 60 --output "$out/dem" --scheme pid_voltage_tuned --scheme economic_mpc \
    --scheme optimum
cp "$out/dem/route.png" docs/figures/route_jacksboro.png
cp "$out/dem/route_map.png" docs/figures/route_map_jacksboro.png
# the study figures come from the full default study (12 min on 2 cores):
#   offroad-mpc sweep --store "$out/sweep.sqlite" && offroad-mpc fit --store "$out/sweep.sqlite" --output "$out/study"
#   offroad-mpc report --store "$out/sweep.sqlite" --output "$out/study"
#   surface_mpc_voltage_8_s.png, surface_economic_mpc.png, study_horizon.png -> docs/figures/study_*.png
echo "figures written to docs/figures"
