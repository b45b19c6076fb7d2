"""Figures (matplotlib, PNG): the thesis's ten-panel run figure (a)-(j), the overlay comparing schemes,
the optimum, energy against horizon, log against simulation, the study's energy surfaces, and for
long routes the profile with speed, power and energy along it and the map of a DEM route."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.cm  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from offroad_mpc.control.planning.spatial_dp import OptimalCrossing  # noqa: E402
from offroad_mpc.report.decimate import display_indices  # noqa: E402
from offroad_mpc.report.palette import BLACK, BLUE, BLUISH_GREEN, GROUND, NO, VERMILLION, look  # noqa: E402
from offroad_mpc.report.route_map import MAP_COLOURS, RouteMap, hillshade  # noqa: E402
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

PANEL_SHORT = {
    "slope_deg": "α",
    "load_torque_Nm": "T_mech",
    "motor_speed_rad_s": "ω",
    "output_power_per_wheel_W": "P_out",
    "normalized_acceleration": "ξ",
    "armature_voltage_V": "V_a",
    "armature_current_A": "I_a",
    "back_emf_V": "E_a",
    "input_power_per_motor_W": "P_in",
    "electromagnetic_torque_Nm": "T_em",
}
"""The symbol of each panel's quantity, for axis titles such as ``V_a [V]``."""

ENERGY_FLOOR_J = 0.05
"""Lower end of the logarithmic energy axis [J]: the cumulative energy of every run starts at 0."""


LOG_ENERGY_SPREAD = 20.0
"""Energy is drawn on a logarithmic axis when the largest total is more than this many times the
smallest (a stalled run beside the terrain-aware schemes)."""


def log_energy(totals: Sequence[float]) -> bool:
    """Whether energies with these totals [J] want a logarithmic axis (:data:`LOG_ENERGY_SPREAD`)."""
    positive = [float(t) for t in totals if t > ENERGY_FLOOR_J]
    return len(positive) > 1 and max(positive) > LOG_ENERGY_SPREAD * min(positive)


def _decimate(signal: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    return display_indices(signal[key], 1000)


def _plot(axis, x: np.ndarray, y: np.ndarray, scheme: str, label: str | None = None, **extra) -> None:
    """Draw one scheme's trace in its look (colour, dash, width)."""
    style = look(scheme)
    axis.plot(x, y, color=style.colour, ls=style.matplotlib_dash, lw=style.matplotlib_width, label=label, **extra)


def _draw_ground(axis, elevation: tuple[np.ndarray, np.ndarray]) -> None:
    """Shade the road profile behind ``axis`` on a twin elevation axis."""
    ground = axis.twinx()
    ground.fill_between(elevation[0], elevation[1], elevation[1].min() - 0.05, color=GROUND, alpha=0.5, lw=0,
                        label="road profile (elevation, right axis)")
    ground.set_ylabel("elevation [m]", fontsize=8, color="#8c6d31")
    ground.tick_params(labelsize=8)
    axis.set_zorder(ground.get_zorder() + 1)
    axis.patch.set_visible(False)


def _save_with_legend(figure, axes: Sequence, columns: int, title: str, path: Path) -> Path:
    """One legend under the panels naming the traces of ``axes``, the title; write and close."""
    handles, labels = [], []
    for axis in axes:
        h, lab = axis.get_legend_handles_labels()
        handles += h
        labels += lab
    figure.legend(handles, labels, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    figure.suptitle(title, fontsize=11)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def ten_panel_figure(
    signal: Mapping[str, np.ndarray],
    title: str,
    path: Path,
    crossing_time_s: float | None = None,
) -> Path:
    """Write the thesis-style figure (a)-(j) of one run, with the finish time marked."""
    # fixed margins: constrained layout would double the rendering time of ``offroad-mpc run``
    figure, axes = plt.subplots(5, 2, figsize=(11, 12), sharex=True)
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.07, top=0.94, hspace=0.32, wspace=0.2)
    for axis, (key, label, unit) in zip(axes.flat, PANELS):
        cut = _decimate(signal, key)
        axis.plot(signal["time_s"][cut], signal[key][cut], lw=1.0, color=BLUE, label="run")
        axis.set_title(label, fontsize=9, loc="left")
        axis.set_ylabel(f"{PANEL_SHORT[key]} [{unit}]", fontsize=8)
        axis.grid(alpha=0.3)
        axis.tick_params(labelsize=8)
        if crossing_time_s is not None:
            axis.axvline(crossing_time_s, color="k", lw=0.8, ls="--", label="crosses the finish")
    for axis in axes[-1]:
        axis.set_xlabel("time [s]", fontsize=8)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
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
    crossings: Mapping[str, tuple[float, float]] | None = None,
) -> Path:
    """Compare schemes: speed over position (with the ditch drawn), energy drawn, voltage and current.

    Parameters
    ----------
    runs : sequence of (str, mapping)
        ``(scheme, signals)``; signals hold ``time_s``, ``position_m``, ``speed_mps``,
        ``energy_drawn_J`` (all motors), ``armature_voltage_V`` and ``armature_current_A``.
    elevation : (numpy.ndarray, numpy.ndarray)
        Road profile: position [m] and elevation [m].
    finish_m, speed_limit_mps : float
        The finish line [m] and the speed limit [m/s], drawn as reference lines.
    title : str
        Figure title.
    path : pathlib.Path
        PNG file to write.
    crossings : mapping of str to (float, float), optional
        ``scheme -> (crossing time [s], energy drawn to cross [J])``, marked on the energy curves.

    Notes
    -----
    The energy drawn is plotted on a logarithmic axis (from :data:`ENERGY_FLOOR_J`): a stalled run
    draws hundreds of joules, the terrain-aware schemes a few, and a linear axis would flatten the
    latter into its baseline. One legend below the panels names every trace and reference line.
    """
    figure, axes = plt.subplots(2, 2, figsize=(12, 9))
    figure.subplots_adjust(left=0.06, right=0.94, bottom=0.16, top=0.93, hspace=0.3, wspace=0.28)
    speed_axis, energy_axis, voltage_axis, current_axis = axes.flat
    _draw_ground(speed_axis, elevation)
    crossings = crossings or {}
    for name, signal in runs:
        cut = _decimate(signal, "speed_mps")
        _plot(speed_axis, signal["position_m"][cut], signal["speed_mps"][cut], name, label=name)
        drawn = np.maximum(signal["energy_drawn_J"], ENERGY_FLOOR_J)
        cut = _decimate(signal, "energy_drawn_J")
        _plot(energy_axis, signal["time_s"][cut], drawn[cut], name)
        if name in crossings:
            style = look(name)
            energy_axis.plot(*crossings[name], "o", color=style.colour, mec="k", mew=0.6, ms=6)
        cut = _decimate(signal, "armature_voltage_V")
        _plot(voltage_axis, signal["time_s"][cut], signal["armature_voltage_V"][cut], name)
        cut = _decimate(signal, "armature_current_A")
        _plot(current_axis, signal["time_s"][cut], signal["armature_current_A"][cut], name)
    speed_axis.axvline(finish_m, color="k", lw=0.8, ls="--", label=f"finish line ({finish_m:g} m)")
    speed_axis.axhline(speed_limit_mps, color=VERMILLION, lw=0.8, ls=":", label=f"speed limit ({speed_limit_mps:g} m/s)")
    energy_axis.plot([], [], "o", color="w", mec="k", mew=0.6, ms=6, label="crosses the finish: energy drawn to cross")
    speed_axis.set_xlim(0, finish_m * 1.1)
    speed_axis.set_xlabel("position [m]")
    speed_axis.set_ylabel("speed [m/s]")
    speed_axis.set_title("speed over the road", fontsize=9, loc="left")
    energy_axis.set_yscale("log")
    energy_axis.set_ylim(bottom=ENERGY_FLOOR_J)
    energy_axis.set_title("electrical energy drawn, both motors (log scale)", fontsize=9, loc="left")
    energy_axis.set_xlabel("time [s]")
    energy_axis.set_ylabel("energy drawn [J]")
    voltage_axis.set_title("armature voltage, per motor", fontsize=9, loc="left")
    voltage_axis.set_xlabel("time [s]")
    voltage_axis.set_ylabel("V_a [V]")
    current_axis.set_title("armature current, per motor", fontsize=9, loc="left")
    current_axis.set_xlabel("time [s]")
    current_axis.set_ylabel("I_a [A]")
    for axis in axes.flat:
        axis.grid(alpha=0.3, which="both" if axis is energy_axis else "major")
    return _save_with_legend(figure, (speed_axis, energy_axis, figure.axes[-1]), 4, title, path)


def optimum_figure(optimum: OptimalCrossing, elevation: tuple[np.ndarray, np.ndarray], speed_limit_mps: float, path: Path) -> Path:
    """The dynamic program's energy-optimal plan against position, over the road profile: speed,
    voltage and current, one quantity (and one unit) per panel."""
    figure, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    figure.subplots_adjust(left=0.08, right=0.92, bottom=0.1, top=0.91, hspace=0.15)
    speed_axis, voltage_axis, current_axis = axes
    for axis in axes:
        _draw_ground(axis, elevation)
        axis.grid(alpha=0.3)
    style = look("optimum")
    speed_axis.plot(optimum.position_m, optimum.speed_mps, color=style.colour, lw=style.matplotlib_width, label="optimum (plan)")
    speed_axis.axhline(speed_limit_mps, color=VERMILLION, lw=0.8, ls=":", label=f"speed limit ({speed_limit_mps:g} m/s)")
    speed_axis.set_ylabel("speed [m/s]")
    midpoints = 0.5 * (optimum.position_m[1:] + optimum.position_m[:-1])
    voltage_axis.step(midpoints, optimum.voltage_V, where="mid", color=style.colour, lw=1.2)
    voltage_axis.set_ylabel("V_a per motor [V]")
    current_axis.step(midpoints, optimum.current_A, where="mid", color=style.colour, lw=1.2)
    current_axis.set_ylabel("I_a per motor [A]")
    current_axis.set_xlabel("position [m]")
    handles, labels = speed_axis.get_legend_handles_labels()
    ground_handles, ground_labels = figure.axes[-1].get_legend_handles_labels()
    figure.legend(handles + ground_handles, labels + ground_labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    figure.suptitle(
        f"Energy-optimal crossing, dynamic-programming plan (objective {optimum.objective}): "
        f"{optimum.energy_drawn_J:.2f} J drawn ({optimum.energy_J:.2f} J net) in {optimum.crossing_time_s:.2f} s\n"
        f"grid {optimum.dx_m:g} m x {optimum.dv_mps:g} m/s; summary.json reports the certified optimum",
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
        colour = look(scheme).colour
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
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.9, hspace=0.25, wspace=0.22)
    log, sim, true = comparison.log, comparison.simulated_measured, comparison.simulated_true
    label = "log (synthetic)" if log.synthetic else "log"
    pairs = [("motor_speed_rad_s", "motor speed [rad/s]"), ("voltage_V", "armature voltage [V]"), ("current_A", "armature current [A]")]
    for axis, (key, name) in zip(axes.flat, pairs):
        axis.plot(log.time_s, getattr(log, key), lw=1.0, label=label, color=VERMILLION)
        axis.plot(sim.time_s, getattr(sim, key), lw=1.0, label="simulation, as measured", color=BLUE)
        if key == "current_A":
            axis.plot(true.time_s, true.current_A, lw=0.8, ls="--", label="simulation, true", color=BLUE)
        axis.set_title(name, fontsize=9, loc="left")
        axis.set_ylabel(name.split(" ")[-1])
        axis.grid(alpha=0.3)
    energy_axis = axes.flat[3]
    for source, colour, style, name in ((log, VERMILLION, "-", label), (sim, BLUE, "-", "simulation, as measured"),
                                         (true, BLUE, "--", "simulation, true")):
        power = source.voltage_V * source.current_A
        energy = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(source.time_s))])
        energy_axis.plot(source.time_s, energy, style, color=colour, lw=1.0, label=name)
    energy_axis.set_title("electrical energy per motor [J]", fontsize=9, loc="left")
    energy_axis.set_ylabel("[J]")
    energy_axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("time [s]")
    handles, labels = axes.flat[2].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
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
                     color=NO, marker="x", s=14, label="did not cross (not fitted)")
    axis.set_xlabel("downhill [deg]")
    axis.set_ylabel("uphill [deg]")
    axis.set_zlabel(f"{metric} [J]")
    axis.set_title(f"{label}: R2 {fit.r_squared:.4f}, RMSE {fit.rmse:.3g} J", fontsize=9)
    axis.legend(fontsize=7, loc="upper left")
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def route_profile_figure(
    runs: Sequence[tuple[str, Mapping[str, np.ndarray]]],
    elevation: tuple[np.ndarray, np.ndarray],
    motor_count: int,
    speed_limit_mps: float,
    title: str,
    path: Path,
    finish_m: float | None = None,
) -> Path:
    """A (long) route along the position: the elevation profile, each run's speed, the electrical
    power both motors draw and the energy drawn so far (one quantity and unit per panel).

    Parameters
    ----------
    runs : sequence of (str, mapping)
        ``(scheme, signals)``; signals hold ``position_m``, ``speed_mps``, ``energy_drawn_J`` (all
        motors) and ``input_power_per_motor_W`` (or ``armature_voltage_V`` and ``armature_current_A``).
    elevation : (numpy.ndarray, numpy.ndarray)
        Road profile: position [m] and elevation [m] (decimated here for display).
    motor_count : int
        Motors driven alike (the per-motor power times this is the robot's).
    speed_limit_mps : float
        Drawn as a reference line [m/s].
    title, path
        Figure title and PNG file.
    finish_m : float, optional
        The finish line [m], drawn in every panel.
    """
    figure, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    figure.subplots_adjust(left=0.08, right=0.98, bottom=0.1, top=0.93, hspace=0.12)
    ground_axis, speed_axis, power_axis, energy_axis = axes
    cut = display_indices(elevation[1], 1500)
    x, z = elevation[0][cut], elevation[1][cut]
    ground_axis.fill_between(x, z, z.min() - 0.05 * max(np.ptp(z), 0.1), color=GROUND, lw=0)
    ground_axis.plot(x, z, color="#8c6d31", lw=0.8, label="road elevation")
    for name, signal in runs:
        position = signal["position_m"]
        cut = display_indices(signal["speed_mps"], 1000)
        _plot(speed_axis, position[cut], signal["speed_mps"][cut], name, label=name)
        power = motor_count * robot_power_per_motor(signal)
        cut = display_indices(power, 1000)
        _plot(power_axis, position[cut], power[cut], name)
        cut = display_indices(signal["energy_drawn_J"], 1000)
        _plot(energy_axis, position[cut], np.maximum(signal["energy_drawn_J"][cut], ENERGY_FLOOR_J), name)
    if log_energy([signal["energy_drawn_J"][-1] for _, signal in runs]):
        energy_axis.set_yscale("log")
        energy_axis.set_ylim(bottom=ENERGY_FLOOR_J)
    speed_axis.axhline(speed_limit_mps, color=VERMILLION, lw=0.8, ls=":", label=f"speed limit ({speed_limit_mps:g} m/s)")
    if finish_m is not None:
        for axis in axes:
            axis.axvline(finish_m, color="k", lw=0.8, ls="--", label=f"finish line ({finish_m:g} m)" if axis is speed_axis else None)
    for axis, ylabel in zip(axes, ("elevation [m]", "speed [m/s]", "electrical power, both motors [W]", "energy drawn [J]")):
        axis.set_ylabel(ylabel, fontsize=9)
        axis.grid(alpha=0.3)
        axis.tick_params(labelsize=8)
    energy_axis.set_xlabel("position along the road [m]")
    energy_axis.set_xlim(0.0, float(elevation[0][-1]))
    return _save_with_legend(figure, (ground_axis, speed_axis), 5, title, path)


def robot_power_per_motor(signal: Mapping[str, np.ndarray]) -> np.ndarray:
    """Electrical input power per motor [W]: the logged one, else armature voltage times current (a plan)."""
    if "input_power_per_motor_W" in signal:
        return np.asarray(signal["input_power_per_motor_W"])
    return np.asarray(signal["armature_voltage_V"]) * np.asarray(signal["armature_current_A"])


def route_map_figure(route: RouteMap, path: Path, stops: Mapping[str, float] | None = None) -> Path:
    """The map of a DEM route: the raster around it as a hillshade coloured by elevation, the path
    from start to finish, and where runs that did not cross stopped.

    Parameters
    ----------
    route : RouteMap
        The route and its raster (:func:`offroad_mpc.report.route_map.route_map`).
    path : pathlib.Path
        PNG file to write.
    stops : mapping of str to float, optional
        ``scheme -> final road position [m]`` of runs that did not cross, marked on the path.
    """
    rgb, norm = hillshade(route)
    figure, axis = plt.subplots(figsize=(8, 7.5))
    figure.subplots_adjust(left=0.12, right=0.88, bottom=0.1, top=0.9)
    axis.imshow(rgb, extent=route.extent, origin="upper", interpolation="bilinear", aspect=route.aspect)
    axis.plot(route.path_x, route.path_y, color="white", lw=3.2)
    axis.plot(route.path_x, route.path_y, color=BLACK, lw=1.6, label="route")
    axis.plot(route.path_x[0], route.path_y[0], "o", color=BLUISH_GREEN, mec="k", ms=8, label="start")
    axis.plot(route.path_x[-1], route.path_y[-1], "s", color=VERMILLION, mec="k", ms=8, label="finish")
    for scheme, position in (stops or {}).items():
        x, y = route.at_road_position(position)
        axis.plot(x, y, "X", color=look(scheme).colour, mec="k", ms=9, label=f"{scheme} stops ({position:.3g} m)")
    xlabel, ylabel = route.axis_titles()
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.ticklabel_format(useOffset=False, style="plain")
    colours = figure.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=MAP_COLOURS), ax=axis, shrink=0.8)
    colours.set_label("elevation [m]")
    axis.legend(fontsize=8, loc="best", framealpha=0.85)
    axis.set_title(
        f"{route.name}: route of {route.real_length_m / 1000:.3g} km on the ground, driven as a "
        f"{route.model_scale * route.real_length_m:.3g} m model (1:{1 / route.model_scale:.0f})\n"
        f"hillshade of the raster (every {route.stride} cell{'s' if route.stride > 1 else ''} drawn), light from the north-west",
        fontsize=9)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path
