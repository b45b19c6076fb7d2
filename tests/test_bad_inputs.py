"""A corpus of bad inputs across every command and file type: each ends in one line naming the
problem, exit status 2, no traceback, and nothing written.

The cases are generated: every numeric field of the scenario's tables given ``true``, a string
and a value beyond its bounds; unknown tables and keys; other encodings; bad terrain CSVs; every
output option given an impossible path; damaged, foreign and other-study stores; options outside
their ranges or choices. They run in-process through :func:`offroad_mpc.cli.main`, the entry
point, with the working directory a fresh temporary one whose contents are compared before and
after.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import annotated_types
import pytest

from offroad_mpc import cli
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import PlanningSettings, Scenario, SimulationSettings
from offroad_mpc.studies.store import ResultStore, config_hash
from offroad_mpc.studies.sweep import StudySpec, study_fingerprint

GOOD_LOG = "time_s,voltage_V,current_A,motor_speed_rad_s,distance_m\n" + "".join(
    f"{0.01 * i:.2f},4.0,0.5,{10.0 + i * 0.1:.2f},{0.001 * i:.4f}\n" for i in range(50))


def _beyond(field) -> list[float]:
    """Values just outside a field's declared bounds."""
    values = []
    for item in field.metadata:
        if isinstance(item, (annotated_types.Gt, annotated_types.Ge)):
            bound = item.gt if isinstance(item, annotated_types.Gt) else item.ge
            values.append(bound - (abs(bound) + 1.0) if isinstance(item, annotated_types.Ge) else bound)
        elif isinstance(item, (annotated_types.Lt, annotated_types.Le)):
            bound = item.lt if isinstance(item, annotated_types.Lt) else item.le
            values.append(bound + abs(bound) + 1.0 if isinstance(item, annotated_types.Le) else bound)
    return values


def _numeric_fields(model) -> list[str]:
    return [name for name, field in model.model_fields.items()
            if field.annotation in (float, int, float | None, int | None)]


def _scenario_tomls() -> list[tuple[str, str, str, str]]:
    """(id, TOML text, a word of the message, what checks it) of bad scenario files.

    What checks it: ``load`` (reading the file: every command), ``schemes`` (the scheme tables,
    checked before any run by every command that runs a scheme) or ``terrain`` (the road, built
    before any run by every command that drives on it).
    """
    tomls = []
    for table, model in (("robot", RobotParams), ("simulation", SimulationSettings), ("planning", PlanningSettings)):
        for name in _numeric_fields(model):
            tomls.append((f"{table}.{name}=true", f"[{table}]\n{name} = true\n", name, "load"))
            tomls.append((f"{table}.{name}=str", f"[{table}]\n{name} = \"5\"\n", name, "load"))
            for value in _beyond(model.model_fields[name]):
                tomls.append((f"{table}.{name}={value:g}", f"[{table}]\n{name} = {value!r}\n", name, "load"))
    tomls += [
        ("unknown-table", "[bogus]\nx = 1\n", "bogus", "load"),
        ("unknown-robot-key", "[robot]\nmasss = 5.0\n", "masss", "load"),
        ("unknown-scheme-table", "[schemes.bogus]\nkp = 1.0\n", "bogus", "schemes"),
        ("unknown-scheme-key", "[schemes.pid_voltage]\nkpp = 1.0\n", "kpp", "schemes"),
        ("voltage-beyond-converter", "[schemes.open_loop_voltage]\nvoltage_V = 1000.0\n", "converter", "schemes"),
        ("current-beyond-converter", "[schemes.open_loop_current]\ncurrent_A = 1000.0\n", "converter", "schemes"),
        ("pid-negative", "[schemes.pid_voltage]\nkp = -1.0\n", "kp", "schemes"),
        ("pid-period-bool", "[schemes.p_current]\nperiod_s = true\n", "period_s", "schemes"),
        ("pid-period-odd", "[schemes.p_current]\nperiod_s = 0.0003\n", "period_s", "schemes"),
        ("mpc-horizon-float", "[schemes.mpc_voltage]\nhorizon_steps = 2.5\n", "horizon_steps", "schemes"),
        ("mpc-solver", "[schemes.mpc_voltage]\nqp_solver = 'magic'\n", "qp_solver", "schemes"),
        ("economic-objective", "[schemes.economic_mpc]\nobjective = 'fast'\n", "objective", "schemes"),
        ("optimum-key", "[schemes.optimum]\ncertify = 3\n", "certify", "schemes"),
        ("segment-1e9", "[terrain]\nsegments = [[1e9, 0.0]]\n", "length_m", "terrain"),
        ("segment-1e-12", "[terrain]\nsegments = [[1e-12, 0.0], [1.0, 5.0]]\n", "length_m", "terrain"),
        ("segment-slope-95", "[terrain]\nsegments = [[1.0, 95.0]]\n", "slope_deg", "terrain"),
        ("segment-bool", "[terrain]\nsegments = [[true, 0.0]]\n", "segments", "load"),
        ("segment-three", "[terrain]\nsegments = [[1.0, 0.0, 3.0]]\n", "segments", "load"),
        ("terrain-name", "[terrain]\nname = 'moon'\n", "moon", "terrain"),
        ("terrain-ditch-up", "[terrain]\ndownhill_deg = 5.0\nuphill_deg = 13.0\n", "downhill_deg", "load"),
        ("duration-not-periods", "[simulation]\nduration_s = 14.01\n", "duration_s", "load"),
        ("period-not-steps", "[simulation]\ncontrol_period_s = 0.0201\n", "control_period_s", "load"),
        ("window-beyond-duration", "[simulation]\nduration_s = 4.0\nwindow_s = 6.0\n", "window_s", "load"),
        ("road-indexing", "[simulation]\nroad_indexing = 'sideways'\n", "road_indexing", "load"),
        ("inf", "[robot]\nmass_kg = inf\n", "mass_kg", "load"),
        ("nan", "[robot]\nmass_kg = nan\n", "mass_kg", "load"),
        ("schemes-not-table", "schemes = 3\n", "schemes", "load"),
        ("robot-not-table", "robot = 5\n", "robot", "load"),
        ("invalid-toml", "robot = [\n", "TOML", "load"),
        ("csv-missing", "[terrain]\ncsv = 'nowhere.csv'\n", "cannot read", "terrain"),
        ("csv-x-y", "[terrain]\ncsv = 'xy.csv'\n", "header", "terrain"),
        ("csv-unitless", "[terrain]\ncsv = 'unitless.csv'\n", "header", "terrain"),
        ("csv-furlong", "[terrain]\ncsv = 'furlong.csv'\n", "furlong", "terrain"),
        ("csv-utf16", "[terrain]\ncsv = 'utf16.csv'\n", "UTF-16", "terrain"),
        ("csv-text-cell", "[terrain]\ncsv = 'text.csv'\n", "not numbers", "terrain"),
        ("csv-decreasing", "[terrain]\ncsv = 'decreasing.csv'\n", "does not increase", "terrain"),
        ("csv-one-row", "[terrain]\ncsv = 'one.csv'\n", "two points", "terrain"),
    ]
    return tomls


SCOPES = {
    "load": ("run", "synthesize-log", "schedule", "horizon", "tune-pid", "slope-grid", "sweep", "analyze"),
    "schemes": ("run", "synthesize-log", "schedule", "horizon", "tune-pid", "slope-grid", "sweep"),
    # sweep and slope-grid make their own ditches, analyze needs no road
    "terrain": ("run", "synthesize-log", "schedule", "horizon", "tune-pid"),
}
"""The commands that check each kind of scenario problem before any work."""

SCENARIOS = _scenario_tomls()

CSVS = {
    "xy.csv": "x,y\n0,0\n1,0\n2,0.1\n",
    "unitless.csv": "distance,elevation\n0,0\n1,0\n2,0.1\n",
    "furlong.csv": "distance_furlong,elevation_furlong\n0,0\n1,0\n",
    "text.csv": "distance_m,elevation_m\n0,0\n1,high\n2,0.1\n",
    "decreasing.csv": "distance_m,elevation_m\n0,0\n2,0\n1,0.1\n",
    "one.csv": "distance_m,elevation_m\n0,0\n",
}

COMMANDS_WITH_CONFIG = SCOPES["load"]


def _prepare(directory: Path) -> None:
    """The input files the cases refer to (made before the directory is snapshotted)."""
    for name, text in CSVS.items():
        (directory / name).write_text(text)
    (directory / "utf16.csv").write_bytes("distance_m,elevation_m\n0,0\n1,0\n".encode("utf-16"))
    for identifier, text, _, _ in SCENARIOS:
        (directory / f"{_safe(identifier)}.toml").write_text(text)
    (directory / "utf16.toml").write_bytes("[robot]\nmass_kg = 5.0\n".encode("utf-16"))
    (directory / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (directory / "latin1.toml").write_bytes("[terrain]\nlabel = 'pente à 13°'\n".encode("latin-1"))
    (directory / "afile").write_text("not a directory\n")
    (directory / "good.csv").write_text(GOOD_LOG)
    (directory / "utf16_log.csv").write_bytes(GOOD_LOG.encode("utf-16"))
    (directory / "columns_log.csv").write_text("t,u\n0,1\n0.01,1\n")
    (directory / "nan_log.csv").write_text(GOOD_LOG.replace("4.0,0.5", "nan,0.5", 1))
    (directory / "mapping.toml").write_text("[log]\ntime = 't'\nbogus = 1\n")
    (directory / "study_unknown.toml").write_text("[study]\nbogus = 1\n")
    (directory / "study_bool.toml").write_text("[study]\nblocking_steps = true\n")
    (directory / "study_empty.toml").write_text("[study]\nschemes = []\n")
    (directory / "study_scheme.toml").write_text("[study]\nschemes = ['warp']\n")
    (directory / "study_other_table.toml").write_text("[study]\nschemes = ['pid_voltage']\n[extra]\nx = 1\n")
    (directory / "study_robot.toml").write_text("[study]\nrobot = { massive = [5.0] }\n")
    _stores(directory)


def _safe(identifier: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in identifier)


def _fake_summary(index: int) -> dict:
    return {"scheme": "pid_voltage", "crossed": True, "energy_J": 10.0 + index, "energy_drawn_J": 12.0 + index,
            "notes": "x" * 400}


def _stores(directory: Path) -> None:
    """Good, damaged and foreign stores."""
    good = directory / "good.sqlite"
    with ResultStore(good) as store:
        spec = StudySpec()
        fingerprint, description = study_fingerprint(spec, Scenario())
        store.claim_study(fingerprint, description)
        for index in range(60):
            case = {"scheme": "pid_voltage", "downhill_deg": -float(index), "uphill_deg": 13.0, "horizon_s": None}
            store.add(config_hash(case), case, _fake_summary(index), None, 1.0)
    data = good.read_bytes()
    (directory / "truncated.sqlite").write_bytes(data[:-1000])
    middle = len(data) // 2 - 4096
    (directory / "garbled.sqlite").write_bytes(data[:middle] + os.urandom(8192) + data[middle + 8192:])
    (directory / "garbage.sqlite").write_bytes(os.urandom(20_000))
    (directory / "text.sqlite").write_text("hello\n")
    (directory / "store_dir.sqlite").mkdir()
    other = sqlite3.connect(directory / "other.sqlite")
    other.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
    other.execute("INSERT INTO customers VALUES (1, 'x')")
    other.commit()
    other.close()
    old = sqlite3.connect(directory / "schema1.sqlite")
    old.execute("CREATE TABLE runs (hash TEXT PRIMARY KEY, scheme TEXT NOT NULL, downhill_deg REAL, uphill_deg REAL, "
                "horizon_s REAL, config TEXT NOT NULL, summary TEXT, error TEXT, elapsed_s REAL, finished_utc TEXT)")
    old.commit()
    old.close()
    nan = directory / "nan.sqlite"
    with ResultStore(nan) as store:
        pass
    raw = sqlite3.connect(nan)
    raw.execute("INSERT INTO runs (hash, scheme, config, summary) VALUES ('a', 'pid_voltage', '{}', '{\"energy_J\": NaN}')")
    raw.commit()
    raw.close()
    (directory / "heavier.toml").write_text("[robot]\nmass_kg = 6.0\n")


def _cases() -> list[tuple[str, list[str], str]]:
    """(id, arguments, a word the message must contain)."""
    cases: list[tuple[str, list[str], str]] = []
    for number, (identifier, _, needle, scope) in enumerate(SCENARIOS):
        file = f"{_safe(identifier)}.toml"
        commands = SCOPES[scope]
        if "=" in identifier:  # a field's value: tried on run and, in turn, one other command
            commands = ("run", commands[1 + number % (len(commands) - 1)])
        for command in commands:
            quiet = [] if command in ("synthesize-log", "analyze") else ["-q"]
            cases.append((f"{command}-config-{identifier}", [command, "--config", file, *quiet], needle))
    for file, needle in (("utf16.toml", "UTF-16"), ("binary.toml", "UTF"), ("latin1.toml", "UTF-8"),
                         ("missing.toml", "cannot read"), ("afile", "TOML"), (".", "directory")):
        for command in COMMANDS_WITH_CONFIG:
            cases.append((f"{command}-config-{file}", [command, "--config", file], needle))
    # every output option given an impossible path
    directory_outputs = {
        "run": ["run", "-q"], "horizon": ["horizon", "-q"], "slope-grid": ["slope-grid", "-q"],
        "schedule": ["schedule", "-q"], "identify": ["identify", "good.csv", "-q"], "compare": ["compare", "good.csv", "-q"],
        "fit": ["fit", "--store", "good.sqlite", "-q"], "report": ["report", "--store", "good.sqlite"],
    }
    file_outputs = {"tune-pid": ["tune-pid", "-q"], "synthesize-log": ["synthesize-log"]}
    for name, arguments in {**directory_outputs, **file_outputs}.items():
        for bad in ("/proc/x", "afile/sub", "/proc/self/nothing/x"):
            cases.append((f"{name}-output-{bad}", [*arguments, "--output", bad], "--output"))
    for name, arguments in directory_outputs.items():
        cases.append((f"{name}-output-file", [*arguments, "--output", "afile"], "--output"))
    for name, arguments in file_outputs.items():
        cases.append((f"{name}-output-directory", [*arguments, "--output", "."], "--output"))
    # stores
    for command, extra in (("sweep", ["--scheme", "pid_voltage", "--downhill", "-47:-47", "--uphill", "13:13", "-q"]),
                           ("fit", ["-q", "--output", "out"]), ("report", ["--output", "out"])):
        for store, needle in (("truncated.sqlite", "damaged"), ("garbled.sqlite", "damaged"),
                              ("garbage.sqlite", "not a results store"), ("text.sqlite", "not a results store"),
                              ("store_dir.sqlite", "directory"), ("other.sqlite", "tables: customers"),
                              ("schema1.sqlite", "schema 1"), ("nan.sqlite", "NaN")):
            cases.append((f"{command}-store-{store}", [command, "--store", store, *extra], needle))
    cases += [
        ("fit-store-missing", ["fit", "--store", "none.sqlite", "--output", "out"], "no such results store"),
        ("report-store-missing", ["report", "--store", "none.sqlite", "--output", "out"], "no such results store"),
        ("sweep-store-other-study", ["sweep", "--store", "good.sqlite", "--config", "heavier.toml", "--scheme", "pid_voltage",
                                     "--downhill", "-47:-47", "--uphill", "13:13", "-q"], "another study"),
        ("sweep-store-unwritable", ["sweep", "--store", "/proc/x/s.sqlite", "--scheme", "pid_voltage", "-q"], "--store"),
    ]
    # options outside their choices or ranges
    options = [
        ("run", ["--scheme", "bogus"], "--scheme"), ("run", ["--scheme", ""], "--scheme"),
        ("run", ["--road-indexing", "sideways"], "--road-indexing"), ("run", ["--rig", "moon"], "--rig"),
        ("run", ["--rig", "rig-30", "--terrain", "ditch"], "--rig"),
        ("run", ["--duration", "-1"], "duration_s"), ("run", ["--duration", "0"], "duration_s"),
        ("run", ["--duration", "nan"], "--duration"), ("run", ["--duration", "inf"], "--duration"),
        ("run", ["--duration", "1e9"], "duration_s"), ("run", ["--duration", "14.01"], "duration_s"),
        ("run", ["--duration", "abc"], "--duration"), ("run", ["--workers", "0"], "--workers"),
        ("run", ["--terrain", "moon"], "moon"), ("run", ["--terrain", "ditch:5,13"], "ditch"),
        ("run", ["--terrain", "ditch:-20"], "ditch"), ("run", ["--terrain", "ditch:-20,95"], "ditch"),
        ("run", ["--terrain", "nowhere.csv"], "cannot read"), ("run", ["--terrain", "xy.csv"], "header"),
        ("run", ["--terrain", "unitless.csv"], "header"), ("run", ["--terrain", "utf16.csv"], "UTF-16"),
        ("run", ["--terrain", "text.csv"], "csv"), ("run", ["--terrain", "furlong.csv"], "header"),
        ("run", ["extra"], "extra"), ("run", ["--bogus"], "--bogus"), ("nonsense", [], "nonsense"),
        ("tune-pid", ["--high", "inf"], "--high"), ("tune-pid", ["--high", "nan"], "--high"),
        ("tune-pid", ["--low", "0"], "--low"), ("tune-pid", ["--low", "10", "--high", "1"], "--high"),
        ("tune-pid", ["--points-per-decade", "0"], "--points-per-decade"),
        ("synthesize-log", ["--seed", "-1"], "--seed"), ("synthesize-log", ["--seed", "1.5"], "--seed"),
        ("synthesize-log", ["--sample-period", "0"], "--sample-period"),
        ("synthesize-log", ["--sample-period", "nan"], "--sample-period"),
        ("synthesize-log", ["--scheme", "optimum"], "--scheme"), ("synthesize-log", ["--scheme", "warp"], "--scheme"),
        ("report", ["--metric", "bogus", "--store", "good.sqlite"], "--metric"),
        ("fit", ["--metric", "bogus", "--store", "good.sqlite"], "--metric"),
        ("fit", ["--metric", "scheme", "--store", "good.sqlite"], "--metric"),
        ("sweep", ["--schemes", ""], "schemes"), ("sweep", ["--schemes", ",,"], "schemes"),
        ("sweep", ["--schemes", "warp"], "warp"), ("sweep", ["--scheme", "warp"], "--scheme"),
        ("sweep", ["--schemes", "pid_voltage,pid_voltage"], "twice"),
        ("sweep", ["--downhill", "5:-3"], "downhill"), ("sweep", ["--downhill", "a:b"], "--downhill"),
        ("sweep", ["--downhill", "-47:0:0"], "downhill"), ("sweep", ["--downhill", "-47:0:-1"], "downhill"),
        ("sweep", ["--downhill", "-47"], "--downhill"), ("sweep", ["--uphill", "-1:5"], "uphill"),
        ("sweep", ["--uphill", "0:13:1:2"], "--uphill"), ("sweep", ["--uphill", "0:1e9:1e-9"], "uphill"),
        ("sweep", ["--horizons", "0"], "--horizon"), ("sweep", ["--horizons", "x"], "--horizons"),
        ("sweep", ["--horizon", "61"], "--horizon"), ("sweep", ["--horizon", "nan"], "--horizon"),
        ("sweep", ["--horizon-schemes", "pid_voltage"], "horizon"), ("sweep", ["--workers", "0"], "--workers"),
        ("sweep", ["--study", "study_unknown.toml"], "bogus"), ("sweep", ["--study", "study_bool.toml"], "blocking_steps"),
        ("sweep", ["--study", "study_empty.toml"], "schemes"), ("sweep", ["--study", "study_scheme.toml"], "warp"),
        ("sweep", ["--study", "study_other_table.toml"], "extra"), ("sweep", ["--study", "study_robot.toml"], "massive"),
        ("sweep", ["--study", "utf16.toml"], "UTF-16"), ("sweep", ["--study", "missing.toml"], "cannot read"),
        ("horizon", ["--horizons", ""], "--horizon"), ("horizon", ["--horizon", "0"], "--horizon"),
        ("horizon", ["--horizons", "4,x"], "--horizons"), ("horizon", ["--horizon", "-4"], "--horizon"),
        ("horizon", ["--terrain", "moon"], "moon"),
        ("schedule", ["--from", "optimum"], "--from"), ("schedule", ["--from", "warp"], "--from"),
        ("schedule", ["--encoder-resolution", "0"], "--encoder-resolution"),
        ("schedule", ["--encoder-resolution", "nan"], "--encoder-resolution"),
        ("slope-grid", ["--points", "1"], "--points"), ("slope-grid", ["--points", "1000"], "--points"),
        ("identify", [], "LOGS"), ("identify", ["missing.csv"], "cannot read"),
        ("identify", ["utf16_log.csv"], "UTF-16"), ("identify", ["columns_log.csv"], "missing column"),
        ("identify", ["nan_log.csv"], "non-finite"), ("identify", ["good.csv", "--mapping", "mapping.toml"], "bogus"),
        ("identify", ["good.csv", "--mapping", "utf16.toml"], "UTF-16"),
        ("compare", [], "LOG_FILE"), ("compare", ["missing.csv"], "cannot read"), ("compare", ["utf16_log.csv"], "UTF-16"),
        ("compare", ["columns_log.csv"], "missing column"), ("compare", ["nan_log.csv"], "non-finite"),
        ("compare", ["good.csv", "--terrain", "moon"], "moon"), ("compare", [".", "-q"], "directory"),
        ("analyze", ["--json", "extra"], "extra"),
    ]
    for number, (command, arguments, needle) in enumerate(options):
        output = ["--output", "out"] if command in directory_outputs else []
        output = ["--output", "out/file.x"] if command in file_outputs else output
        cases.append((f"{command}-option-{number}-{'_'.join(arguments)[:40]}", [command, *arguments, *output], needle))
    return cases


CASES = _cases()


def test_the_corpus_is_large_and_covers_every_command():
    assert len(CASES) >= 300
    commands = {arguments[0] for _, arguments, _ in CASES}
    assert {"run", "tune-pid", "horizon", "slope-grid", "schedule", "synthesize-log", "identify", "compare", "sweep",
            "fit", "report", "analyze"} <= commands


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    directory = tmp_path_factory.mktemp("bad_inputs")
    _prepare(directory)
    return directory


def _tree(directory: Path) -> dict[str, tuple[int, int]]:
    return {str(path.relative_to(directory)): (path.stat().st_size, path.stat().st_mtime_ns)
            for path in directory.rglob("*")}


@pytest.mark.parametrize("identifier, arguments, needle", CASES, ids=[case[0] for case in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(identifier, arguments, needle, workspace, monkeypatch, capsys):
    monkeypatch.chdir(workspace)
    before = _tree(workspace)
    with pytest.raises(SystemExit) as exit_:
        cli.main(arguments)
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert exit_.value.code == 2, captured.err + captured.out
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    assert needle.lower() in lines[0].lower(), lines[0]
    assert _tree(workspace) == before
