"""Figures (matplotlib, PNG): the thesis's ten-panel run figure (a)-(j), the overlay comparing schemes,
the optimum, energy against horizon, log against simulation and the study's energy surfaces."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing  # noqa: E402
from offroad_mpc.robot.compare import Comparison  # noqa: E402
from offroad_mpc.studies.fit import SurfaceFit  # noqa: E402

PANELS: tuple[tuple[str, str, str], ...] = (
    ("slope_deg", "(a) road slope α", "deg"),
    ("load_torque_Nm", "(b) load torque T_mech", "N m"),
    ("motor_speed_rad_s", "(c) motor speed ω", "rad/s"),
    ("output_power_per_wheel_W", "(d) output power per wheel P_out", "W"),
    ("normalized_acceleration", "(e) normalised acceleration ξ", "–"),
    ("armature_voltage_V", "(f) armature voltage V_a", "V"),
    ("armature_current_A", "(g) armature current I_a", "A"),
    ("back_emf_V", "(h) back-emf E_a", "V"),
    ("input_power_per_motor_W", "(i) input power per motor P_in", "W"),
    ("electromagnetic_torque_Nm", "(j) electromagnetic torque T_em", "N m"),
)

SCHEME_COLOURS = {
    "open_loop_voltage": "#7f7f7f",
    "open_loop_current": "#bcbd22",
    "pid_voltage": "#d62728",
    "pid_voltage_tuned": "#ff7f0e",
    "p_current": "#9467bd",
    "mpc_voltage": "#1f77b4",
    "mpc_current": "#17becf",
    "economic_mpc": "#2ca02c",
    "optimum": "#000000",
}


def _decimate(signal: Mapping[str, np.ndarray], points: int = 2000) -> slice:
    step = max(1, len(signal["time_s"]) // points)
    return slice(None, None, step)


def _draw_ground(axis, elevation: tuple[np.ndarray, np.ndarray]) -> None:
    """Shade the road profile behind ``axis`` on a twin elevation axis."""
    ground = axis.twinx()
    ground.fill_between(elevation[0], elevation[1], elevation[1].min() - 0.05, color="#d9c8a9", alpha=0.5, lw=0)
    ground.set_ylabel("elevation [m]", fontsize=8, color="#8c6d31")
    ground.tick_params(labelsize=8)
    axis.set_zorder(ground.get_zorder() + 1)
    axis.patch.set_visible(False)


def ten_panel_figure(
    signal: Mapping[str, np.ndarray],
    title: str,
    path: Path,
    crossing_time_s: float | None = None,
) -> Path:
    """Write the thesis-style figure (a)-(j) of one run, with the finish time marked."""
    cut = _decimate(signal)
    t = signal["time_s"][cut]
    # fixed margins: constrained layout would double the rendering time of ``offroad-mpc run``
    figure, axes = plt.subplots(5, 2, figsize=(11, 12), sharex=True)
    figure.subplots_adjust(left=0.07, right=0.98, bottom=0.05, top=0.94, hspace=0.32, wspace=0.18)
    for axis, (key, label, unit) in zip(axes.flat, PANELS):
        axis.plot(t, signal[key][cut], lw=1.0, color="#1f77b4")
        axis.set_title(label, fontsize=9, loc="left")
        axis.set_ylabel(unit, fontsize=8)
        axis.grid(alpha=0.3)
        axis.tick_params(labelsize=8)
        if crossing_time_s is not None:
            axis.axvline(crossing_time_s, color="#2ca02c", lw=0.8, ls="--")
    for axis in axes[-1]:
        axis.set_xlabel("time [s]", fontsize=8)
    figure.suptitle(title, fontsize=11)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def overlay_figure(
    runs: Sequence[tuple[str, Mapping[str, np.ndarray]]],
    elevation: tuple[np.ndarray, np.ndarray],
    finish_m: float,
    speed_limit_mps: float,
    title: str,
    path: Path,
) -> Path:
    """Compare schemes: speed over position (with the ditch drawn), voltage, current and energy."""
    figure, axes = plt.subplots(2, 2, figsize=(12, 8))
    figure.subplots_adjust(left=0.06, right=0.94, bottom=0.07, top=0.92, hspace=0.3, wspace=0.28)
    speed_axis, energy_axis, voltage_axis, current_axis = axes.flat
    _draw_ground(speed_axis, elevation)
    for name, signal in runs:
        cut = _decimate(signal)
        colour = SCHEME_COLOURS.get(name)
        speed_axis.plot(signal["position_m"][cut], signal["speed_mps"][cut], lw=1.2, label=name, color=colour)
        energy_axis.plot(signal["time_s"][cut], signal["energy_J"][cut], lw=1.2, label=name, color=colour)
        voltage_axis.plot(signal["time_s"][cut], signal["armature_voltage_V"][cut], lw=0.9, label=name, color=colour)
        current_axis.plot(signal["time_s"][cut], signal["armature_current_A"][cut], lw=0.9, label=name, color=colour)
    speed_axis.axvline(finish_m, color="k", lw=0.8, ls="--")
    speed_axis.axhline(speed_limit_mps, color="#d62728", lw=0.8, ls=":")
    speed_axis.set_xlim(0, finish_m * 1.1)
    speed_axis.set_xlabel("position [m]")
    speed_axis.set_ylabel("speed [m/s]")
    speed_axis.set_title("speed over the road (finish dashed, speed limit dotted)", fontsize=9, loc="left")
    energy_axis.set_title("electrical energy, both motors (regeneration credited)", fontsize=9, loc="left")
    energy_axis.set_xlabel("time [s]")
    energy_axis.set_ylabel("J")
    voltage_axis.set_title("armature voltage", fontsize=9, loc="left")
    voltage_axis.set_xlabel("time [s]")
    voltage_axis.set_ylabel("V")
    current_axis.set_title("armature current", fontsize=9, loc="left")
    current_axis.set_xlabel("time [s]")
    current_axis.set_ylabel("A")
    for axis in axes.flat:
        axis.grid(alpha=0.3)
    energy_axis.legend(fontsize=8)
    figure.suptitle(title, fontsize=11)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def optimum_figure(optimum: OptimalCrossing, elevation: tuple[np.ndarray, np.ndarray], speed_limit_mps: float, path: Path) -> Path:
    """The energy-optimal speed and voltage profiles against position, over the road profile."""
    figure, (speed_axis, voltage_axis) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    figure.subplots_adjust(left=0.08, right=0.92, bottom=0.08, top=0.91, hspace=0.12)
    for axis in (speed_axis, voltage_axis):
        _draw_ground(axis, elevation)
        axis.grid(alpha=0.3)
    speed_axis.plot(optimum.position_m, optimum.speed_mps, color="k", lw=1.4)
    speed_axis.axhline(speed_limit_mps, color="#d62728", lw=0.8, ls=":")
    speed_axis.set_ylabel("speed [m/s]")
    midpoints = 0.5 * (optimum.position_m[1:] + optimum.position_m[:-1])
    voltage_axis.step(midpoints, optimum.voltage_V, where="mid", color="#1f77b4", lw=1.2, label="voltage [V]")
    voltage_axis.step(midpoints, optimum.current_A, where="mid", color="#ff7f0e", lw=1.0, label="current [A]")
    voltage_axis.set_ylabel("V, A (per motor)")
    voltage_axis.set_xlabel("position [m]")
    voltage_axis.legend(fontsize=8, loc="lower left")
    figure.suptitle(
        f"Energy-optimal crossing ({optimum.objective}): {optimum.energy_drawn_J:.2f} J drawn "
        f"({optimum.energy_J:.2f} J net) in {optimum.crossing_time_s:.2f} s; grid {optimum.dx_m:g} m x {optimum.dv_mps:g} m/s",
        fontsize=10,
    )
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def horizon_figure(rows, terrain_name: str, path: Path) -> Path:
    """Energy drawn (window and to cross) against prediction horizon, per scheme (thesis 5-2..5-7)."""
    figure, axis = plt.subplots(figsize=(8, 5))
    figure.subplots_adjust(left=0.1, right=0.97, bottom=0.12, top=0.9)
    for scheme in dict.fromkeys(r["scheme"] for r in rows):
        mine = [r for r in rows if r["scheme"] == scheme]
        h = [r["horizon_s"] for r in mine]
        colour = SCHEME_COLOURS.get(scheme)
        axis.plot(h, [r["energy_drawn_J"] for r in mine], "o-", color=colour, label=f"{scheme}: drawn in the window")
        crossed = [(r["horizon_s"], r["energy_drawn_to_cross_J"]) for r in mine if r["energy_drawn_to_cross_J"] is not None]
        if crossed:
            axis.plot(*zip(*crossed), "s--", color=colour, label=f"{scheme}: drawn to cross")
        for r in mine:
            if not r["crossed"]:
                axis.annotate("stalls", (r["horizon_s"], r["energy_drawn_J"]), fontsize=7, textcoords="offset points", xytext=(0, 6))
    energies = [r["energy_drawn_J"] for r in rows if r["energy_drawn_J"] and r["energy_drawn_J"] > 0]
    if energies and max(energies) / min(energies) > 20:
        axis.set_yscale("log")  # stalled runs (hundreds of J) beside crossings (a few J)
    axis.set_xlabel("prediction horizon [s]")
    axis.set_ylabel("electrical energy drawn, both motors [J]")
    axis.grid(alpha=0.3, which="both")
    axis.legend(fontsize=8)
    axis.set_title(f"Energy against prediction horizon on {terrain_name}", fontsize=10)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def comparison_figure(comparison: Comparison, path: Path, title: str) -> Path:
    """Speed, voltage, current and cumulative energy, log against simulation (thesis Figures 4-1..4-4)."""
    figure, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=0.9, hspace=0.25, wspace=0.22)
    log, sim, true = comparison.log, comparison.simulated_measured, comparison.simulated_true
    label = "log (synthetic)" if log.synthetic else "log"
    pairs = [("motor_speed_rad_s", "motor speed [rad/s]"), ("voltage_V", "armature voltage [V]"), ("current_A", "armature current [A]")]
    for axis, (key, name) in zip(axes.flat, pairs):
        axis.plot(log.time_s, getattr(log, key), lw=1.0, label=label, color="#d62728")
        axis.plot(sim.time_s, getattr(sim, key), lw=1.0, label="simulation, as measured", color="#1f77b4")
        if key == "current_A":
            axis.plot(true.time_s, true.current_A, lw=0.8, ls="--", label="simulation, true", color="#1f77b4")
        axis.set_title(name, fontsize=9, loc="left")
        axis.grid(alpha=0.3)
    energy_axis = axes.flat[3]
    for source, colour, style, name in ((log, "#d62728", "-", label), (sim, "#1f77b4", "-", "simulation, as measured"),
                                         (true, "#1f77b4", "--", "simulation, true")):
        power = source.voltage_V * source.current_A
        energy = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(source.time_s))])
        energy_axis.plot(source.time_s, energy, style, color=colour, lw=1.0, label=name)
    energy_axis.set_title("electrical energy per motor [J]", fontsize=9, loc="left")
    energy_axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("time [s]")
    axes.flat[0].legend(fontsize=8)
    energy_axis.legend(fontsize=8)
    figure.suptitle(title, fontsize=10)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def surface_figure(fit: SurfaceFit, rows: list[dict[str, Any]], label: str, metric: str, path: Path) -> Path:
    """Energy surface with the data points, failures drawn separately (thesis Figures 5-1 .. 5-8)."""
    figure = plt.figure(figsize=(8, 6))
    axis = figure.add_subplot(projection="3d")
    ok = [r for r in rows if r["summary"] and r["summary"].get("crossed")]
    bad = [r for r in rows if r not in ok]
    up = np.linspace(min(r["uphill_deg"] for r in rows), max(r["uphill_deg"] for r in rows), 30)
    down = np.linspace(min(r["downhill_deg"] for r in rows), max(r["downhill_deg"] for r in rows), 30)
    U, D = np.meshgrid(up, down)
    axis.plot_surface(D, U, fit.evaluate(U, D), cmap="viridis", alpha=0.6, linewidth=0)
    axis.scatter([r["downhill_deg"] for r in ok], [r["uphill_deg"] for r in ok], [r["summary"][metric] for r in ok],
                 color="k", s=8, label="crossed (fitted)")
    if bad:
        axis.scatter([r["downhill_deg"] for r in bad], [r["uphill_deg"] for r in bad], np.full(len(bad), np.nanmin(fit.evaluate(U, D))),
                     color="#d62728", marker="x", s=14, label="did not cross (not fitted)")
    axis.set_xlabel("downhill [deg]")
    axis.set_ylabel("uphill [deg]")
    axis.set_zlabel(f"{metric} [J]")
    axis.set_title(f"{label}: R2 {fit.r_squared:.4f}, RMSE {fit.rmse:.3g} J", fontsize=9)
    axis.legend(fontsize=7, loc="upper left")
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def traversability_figure(rows: Sequence[dict[str, Any]], gradeability: Mapping[str, Mapping[str, float]],
                          path: Path) -> Path:
    """Crossable ditches per ground (one panel each): the optimum's region shaded, the economic MPC
    and the tuned PID marked where they cross; the title gives the climb limits by motor and adhesion."""
    grounds = list(dict.fromkeys(r["ground"] for r in rows))
    columns = min(4, len(grounds))
    lines = int(np.ceil(len(grounds) / columns))
    figure, axes = plt.subplots(lines, columns, figsize=(3.4 * columns, 3.0 * lines), squeeze=False, sharex=True,
                                sharey=True)
    for axis, ground in zip(axes.ravel(), grounds):
        mine = [r for r in rows if r["ground"] == ground]
        down = np.array([r["downhill_deg"] for r in mine])
        up = np.array([r["uphill_deg"] for r in mine])
        for key, style in (("optimum_crossed", dict(marker="s", s=160, color="0.8", label="optimum")),
                           ("economic_mpc_crossed", dict(marker="o", s=40, color="tab:blue", label="economic MPC")),
                           ("pid_voltage_tuned_crossed", dict(marker="x", s=40, color="tab:red", label="tuned PID"))):
            crossed = np.array([bool(r[key]) for r in mine])
            axis.scatter(down[crossed], up[crossed], **style)
        axis.scatter(down, up, marker=".", s=6, color="k")
        limits = gradeability.get(ground, {})
        adhesion = limits.get("adhesion_deg", np.inf)
        axis.set_title(f"{ground}\nclimb: motor {limits.get('motor_deg', np.nan):.1f}°, "
                       f"adhesion {'∞' if not np.isfinite(adhesion) else f'{adhesion:.1f}°'}", fontsize=8)
        axis.grid(alpha=0.3)
    for axis in axes.ravel()[len(grounds):]:
        axis.set_visible(False)
    for axis in axes[-1]:
        axis.set_xlabel("downhill [deg]")
    for axis in axes[:, 0]:
        axis.set_ylabel("uphill [deg]")
    axes.ravel()[0].legend(fontsize=7, loc="lower left")
    figure.suptitle("Crossable ditches per ground type (markers: crossed)", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
