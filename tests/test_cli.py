"""The command line end to end: outputs, the summary contract, clean errors with exit status 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.scenario import Scenario

PROJECT = Path(__file__).resolve().parents[1]


def cli(*arguments, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "offroad_mpc.cli", *arguments], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_run_writes_summary_time_series_and_figures(tmp_path):
    result = cli("run", "--output", str(tmp_path), "--scheme", "pid_voltage", "--scheme", "open_loop_voltage")
    assert result.returncode == 0, result.stderr
    assert "pid_voltage" in result.stdout and "energy balance residual" in result.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [run["scheme"] for run in summary["runs"]] == ["pid_voltage", "open_loop_voltage"]
    assert summary["scenario"]["terrain"]["name"] == "ditch"
    assert summary["scenario"]["robot"]["mass_kg"] == 5.0
    for name in ("pid_voltage", "open_loop_voltage"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        header = (tmp_path / f"{name}.csv").read_text().splitlines()[0].split(",")
        for column in ("time_s", "slope_deg", "load_torque_Nm", "motor_speed_rad_s", "output_power_per_wheel_W",
                       "normalized_acceleration", "armature_voltage_V", "armature_current_A", "back_emf_V",
                       "input_power_per_motor_W", "electromagnetic_torque_Nm", "position_m", "speed_mps", "energy_J"):
            assert column in header
    assert (tmp_path / "comparison.png").exists()


def test_run_with_config_terrain_and_time_indexing(tmp_path):
    config = tmp_path / "scenario.toml"
    config.write_text('[robot]\nmass_kg = 6.0\n[simulation]\nduration_s = 4.0\n[schemes.open_loop_voltage]\nvoltage_V = 3.0\n')
    result = cli("run", "--config", str(config), "--terrain", "ditch:-30,10", "--road-indexing", "time",
                 "--scheme", "open_loop_voltage", "--output", str(tmp_path / "out"), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    assert result.stdout == ""
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scenario"]["robot"]["mass_kg"] == 6.0
    assert summary["scenario"]["simulation"]["road_indexing"] == "time"
    assert summary["scenario"]["terrain"]["segments"][1]["slope_deg"] == pytest.approx(-30.0)
    assert summary["runs"][0]["controller"]["command_V"] == 3.0


@pytest.mark.parametrize(
    "toml, needle",
    [
        ("[robot]\nmass_kg = -5\n", "robot.mass_kg = -5 is invalid"),
        ("[robot]\ngearbox_efficiency = 1.5\n", "allowed range (0, 1]"),
        ("[robot]\nmasss = 5\n", "robot.masss: unknown field"),
        ("[simulation]\nduration_s = 0\n", "simulation.duration_s"),
        ("[terrain]\nname = 'moon'\n", "unknown"),
        ("[schemes.pid_voltage]\nkp = -1\n", "schemes.pid_voltage.kp"),
        ("robot = [\n", "not valid TOML"),
    ],
)
def test_bad_scenarios_exit_2_with_one_line(tmp_path, toml, needle):
    config = tmp_path / "bad.toml"
    config.write_text(toml)
    result = cli("run", "--config", str(config), "--output", str(tmp_path / "out"), "-q", "--no-figures")
    assert result.returncode == 2
    assert needle in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "arguments, needle",
    [
        (("--scheme", "fuzzy"), "is not one of"),
        (("--terrain", "nowhere.csv"), "cannot read"),
        (("--duration", "-3"), "duration_s"),
        (("--config", "missing.toml"), "cannot read"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, arguments, needle):
    result = cli("run", *arguments, "--output", str(tmp_path), "-q", "--no-figures", cwd=tmp_path)
    assert result.returncode == 2
    assert needle in result.stderr and "Traceback" not in result.stderr


def test_tune_pid_small_grid(tmp_path):
    out = tmp_path / "tuned.json"
    result = cli("tune-pid", "--low", "0.1", "--high", "10", "--refine-per-decade", "2", "--workers", "2",
                 "--output", str(out), "-q")
    assert result.returncode == 0, result.stderr
    record = json.loads(out.read_text())
    assert record["evaluated_candidates"] >= 27
    assert set(record["gains"]) == {"kp", "ki", "kd"}
    assert "IAE" in record["objective"]


def test_scenario_file_resolves_csv_relative_to_itself(tmp_path):
    (tmp_path / "hill.csv").write_text("distance_m,elevation_m\n0,0\n1,0\n2,0.2\n3,0.2\n")
    (tmp_path / "s.toml").write_text('[terrain]\ncsv = "hill.csv"\n')
    terrain = Scenario.load(tmp_path / "s.toml").build_terrain()
    assert terrain.finish_m == pytest.approx(2 + (1 + 0.04) ** 0.5)
    (tmp_path / "two.toml").write_text('[terrain]\nname = "ditch"\ncsv = "hill.csv"\n')
    with pytest.raises(InputError, match="only one of"):
        Scenario.load(tmp_path / "two.toml")


def test_analyze_text_and_json():
    text = cli("analyze")
    assert text.returncode == 0, text.stderr
    assert "G(z), T = 0.02 s" in text.stdout and "does not follow from Table 2-1" in text.stdout
    result = cli("analyze", "--json")
    data = json.loads(result.stdout)
    labels = [record["label"] for record in data["transfer_functions"]]
    assert "G(z), T = 0.1 s, parameters behind the thesis's (5-2)" in labels
    thesis = next(r for r in data["transfer_functions"] if r["label"] == "G(z), T = 0.02 s, parameters behind the thesis's (5-2)")
    # the printed (5-5) denominator z^2 - 0.566 z + 0.132
    assert thesis["denominator"] == pytest.approx([1.0, -0.566, 0.132], abs=1e-3)
    assert data["discrete_pid"][0]["denominator"] == [1.0, -1.0, 0.0] or data["discrete_pid"][0]["denominator"] == [1.0, -1.0]


def test_run_reports_the_optimum_and_the_ratio(tmp_path):
    result = cli("run", "--scheme", "economic_mpc", "--scheme", "optimum", "--output", str(tmp_path), "-q", "--no-figures")
    assert result.returncode == 0, result.stderr
    runs = {r["scheme"]: r for r in json.loads((tmp_path / "summary.json").read_text())["runs"]}
    contract = {"scheme", "manipulated_variable", "crossed", "crossing_time_s", "energy_J", "energy_drawn_J",
                "energy_to_cross_J", "energy_drawn_to_cross_J", "peak_power_W", "max_speed_mps", "final_position_m",
                "saturation_time_s", "stalled", "practicable", "energy_balance_residual"}
    for run in runs.values():
        assert contract <= set(run)
    assert runs["optimum"]["energy_drawn_to_cross_over_optimum"] == pytest.approx(1.0)
    assert 0.9 < runs["economic_mpc"]["energy_drawn_to_cross_over_optimum"] <= 1.05
    header = (tmp_path / "optimum.csv").read_text().splitlines()[0]
    assert header == "position_m,speed_mps,time_s,armature_voltage_V,armature_current_A"


def test_schedule_export_and_replay_through_the_cli(tmp_path):
    result = cli("schedule", "--from", "pid_voltage_tuned", "--no-robustness", "--output", str(tmp_path), "-q")
    assert result.returncode == 0, result.stderr
    file = tmp_path / "schedule_pid_voltage_tuned.json"
    assert file.exists() and (tmp_path / "schedule_pid_voltage_tuned.csv").exists()
    config = tmp_path / "replay.toml"
    config.write_text(f'[schemes.schedule]\nfile = "{file}"\nencoder_resolution_m = 0.0005\n')
    run = cli("run", "--config", str(config), "--scheme", "schedule", "--output", str(tmp_path / "out"), "-q", "--no-figures")
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["runs"][0]
    assert summary["scheme"] == "schedule" and summary["crossed"]
    bad = cli("schedule", "--from", "nothing", "--output", str(tmp_path), "-q")
    assert bad.returncode == 2 and "is not one of" in bad.stderr


def test_schedule_with_its_robustness_table_through_the_cli(tmp_path):
    # the replay on varied robots beside the closed loop (the default): once shadowed by the
    # `robustness` command's own name and ended in an internal error
    result = cli("schedule", "--from", "pid_voltage_tuned", "--output", str(tmp_path), "-q")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "schedule_pid_voltage_tuned_robustness.json").exists()


def test_rig_preset_sets_duty_cycle_and_stretch(tmp_path):
    result = cli("run", "--rig", "rig-47-13", "--scheme", "open_loop_voltage", "--output", str(tmp_path), "-q", "--no-figures")
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"]["robot"]["voltage_limit_V"] == pytest.approx(0.6 * 7.2)
    assert summary["scenario"]["terrain"]["finish_m"] == pytest.approx(2.6)
    assert summary["runs"][0]["controller"]["command_V"] == pytest.approx(4.32)
    assert summary["scenario"]["rig"] == {"name": "rig-47-13", "duty_cycle": 0.6, "reverse": True}
    bad = cli("run", "--rig", "moon", "-q", "--no-figures", "--output", str(tmp_path))
    assert bad.returncode == 2 and "is not one of" in bad.stderr


@pytest.mark.parametrize("arguments", [("run", "extra"), ("run", "--bogus"), ("nonsense",)])
def test_usage_errors_exit_2_without_traceback(arguments):
    result = cli(*arguments)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "│" not in result.stderr.splitlines()[-1]


def test_named_route_runs_from_the_command_line_with_sections(tmp_path):
    result = cli("run", "--config", str(PROJECT / "scenarios" / "route_1km.toml"), "--terrain", "route:iso-c-ditches,length=40",
                 "--duration", "30", "--scheme", "open_loop_voltage", "--output", str(tmp_path), "-q")
    assert result.returncode == 0, result.stderr
    lines = (tmp_path / "sections.csv").read_text().splitlines()
    assert lines[0].startswith("scheme,section,kind,start_m,end_m")
    features = [line for line in lines[1:] if ",feature," in line]
    assert len(features) == 3 and all(",True," in line for line in features)
    run = json.loads((tmp_path / "summary.json").read_text())["runs"][0]
    assert [row["kind"] for row in run["sections"]].count("feature") == 3


def test_raster_without_crs_and_gpx_without_elevations_exit_2(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    with rasterio.open(tmp_path / "nocrs.tif", "w", driver="GTiff", height=20, width=20, count=1, dtype="float64",
                       transform=from_origin(0.0, 20.0, 1.0, 1.0)) as sink:
        sink.write(np.zeros((20, 20)), 1)
    (tmp_path / "noele.gpx").write_text(
        '<?xml version="1.0"?><gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>'
        '<trkpt lat="36.0" lon="-84.0"></trkpt><trkpt lat="36.001" lon="-84.0"></trkpt></trkseg></trk></gpx>')
    for terrain, needle in (("dem:nocrs.tif,route=2 2;10 10", "the raster has no CRS"),
                            ("gpx:noele.gpx", "the track has no elevations")):
        result = cli("run", "--terrain", terrain, "--scheme", "open_loop_voltage", "--output", str(tmp_path / "out"), "-q",
                     "--no-figures", cwd=tmp_path)
        assert result.returncode == 2
        assert needle in result.stderr and "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
