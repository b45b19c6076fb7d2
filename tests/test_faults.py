"""Faults survived: a killed worker, a killed main process, a Dask cluster without workers, an
unreachable scheduler, two sweeps on one store, a killed run. Each ends as stated, with no row
lost or duplicated and no output half-written."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import offroad_mpc.studies.sweep as sweep_module
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import OutputUnit, atomic_write_text, parse_strict_json
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.workers import WorkerLost, resilient_map
from offroad_mpc.studies.store import WORKER_LOST, ResultStore
from offroad_mpc.studies.sweep import AngleRange, StudySpec, SweepAborted, sweep

def _die_once_then_square(job):
    """Kill this worker process the first time a job is seen (a mark file remembers), then work."""
    value, marks = job
    mark = Path(marks) / f"seen-{value}"
    if value % 3 == 0 and not mark.exists():
        mark.write_text("x")
        os.kill(os.getpid(), signal.SIGKILL)
    return value * value


def _always_die_on_seven(job):
    value, _ = job
    if value == 7:
        os.kill(os.getpid(), signal.SIGKILL)
    return value * value


def test_a_killed_worker_is_retried_and_the_others_go_on(tmp_path):
    jobs = [(value, str(tmp_path)) for value in range(10)]
    results = dict(resilient_map(_die_once_then_square, jobs, workers=2))
    assert results == {index: value * value for index, (value, _) in enumerate(jobs)}
    assert sorted(path.name for path in tmp_path.iterdir()) == ["seen-0", "seen-3", "seen-6", "seen-9"]


def test_a_job_that_kills_every_worker_is_reported_lost_and_the_others_finish(tmp_path):
    jobs = [(value, str(tmp_path)) for value in range(10)]
    results = dict(resilient_map(_always_die_on_seven, jobs, workers=2, attempts=3))
    assert isinstance(results.pop(7), WorkerLost)
    assert results == {value: value * value for value in range(10) if value != 7}


def _fake_case(arguments):
    """A stand-in for a run (fast): kills its worker for the case at -47 deg unless told not to."""
    key, case, _ = arguments
    if case["downhill_deg"] == -47.0 and not os.environ.get("FAULTS_HEALED"):
        os.kill(os.getpid(), signal.SIGKILL)
    return key, case, {"scheme": case["scheme"], "crossed": True, "energy_J": 1.0 + case["downhill_deg"]}, None, 0.01


SPEC = StudySpec(downhill=AngleRange(start=-47, stop=-45), uphill=AngleRange(start=12, stop=13),
                 schemes=["open_loop_voltage"])


def test_a_sweep_records_a_lost_case_goes_on_and_the_next_sweep_runs_it(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_module, "run_case", _fake_case)
    monkeypatch.delenv("FAULTS_HEALED", raising=False)
    store = tmp_path / "s.sqlite"
    counts = sweep(SPEC, Scenario(), store, workers=2)
    assert counts == {"cases": 6, "already_stored": 0, "computed": 4, "failed": 0, "lost": 2}
    with ResultStore(store) as results:
        rows = results.rows()
    lost = [row for row in rows if row["error_kind"] == WORKER_LOST]
    assert len(rows) == 6 and len(lost) == 2 and {row["downhill_deg"] for row in lost} == {-47.0}
    monkeypatch.setenv("FAULTS_HEALED", "1")
    again = sweep(SPEC, Scenario(), store, workers=2)
    assert again["computed"] == 2 and again["already_stored"] == 4 and again["lost"] == 0
    with ResultStore(store) as results:
        rows = results.rows()
    assert len(rows) == 6 and len({row["hash"] for row in rows}) == 6
    assert all(row["error"] is None and row["summary"]["crossed"] for row in rows)


WORKER_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from offroad_mpc.core.workers import resilient_map

    def nap(seconds):
        print(f"worker {os.getpid()}", flush=True)
        time.sleep(seconds)
        return seconds

    if __name__ == "__main__":
        print("main", os.getpid(), flush=True)
        for _ in resilient_map(nap, [120, 120], workers=2):
            pass
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as stat:  # a zombie is dead
        return stat.read().split(")")[-1].split()[0] != "Z"


def test_killing_the_main_process_stops_its_workers(tmp_path):
    script = tmp_path / "naps.py"
    script.write_text(WORKER_SCRIPT)
    process = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        first = process.stdout.readline().split()
        assert first[0] == "main"
        # the two workers write to one pipe: their lines can interleave ("worker 12worker 34\n\n"),
        # so the pids are read from the text, not one per line
        seen = ""
        while len(re.findall(r"worker (\d+)", seen)) < 2:
            line = process.stdout.readline()
            assert line, f"the script ended before both workers started: {seen!r}"
            seen += line
        workers = [int(pid) for pid in re.findall(r"worker (\d+)", seen)]
        assert all(_alive(pid) for pid in workers)
        process.kill()
        process.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(pid) for pid in workers)
    finally:
        process.kill()


def test_a_dask_cluster_without_workers_ends_the_sweep_and_the_store_resumes(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    monkeypatch.setattr(sweep_module, "run_case", _fake_case)
    monkeypatch.setenv("FAULTS_HEALED", "1")
    store = tmp_path / "d.sqlite"
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        started = time.monotonic()
        with pytest.raises(SweepAborted, match="no Dask worker for 2 s; 6 cases not run"):
            sweep(SPEC, Scenario(), store, scheduler=client, no_worker_timeout_s=2.0)
        assert time.monotonic() - started < 30
    with ResultStore(store) as results:
        assert results.rows() == [] and results.study() is not None
    resumed = sweep(SPEC, Scenario(), store, workers=1)
    assert resumed["computed"] == 6 and resumed["already_stored"] == 0


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _stored(store: Path) -> list[tuple]:
    """``(hash, error_kind)`` of every stored run, read without the store's lock (the sweep writes)."""
    if not store.exists():
        return []
    with contextlib.closing(sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)) as connection:
        try:
            return connection.execute("SELECT hash, error_kind FROM runs").fetchall()
        except sqlite3.OperationalError:  # the sweep has not created its tables yet
            return []


@pytest.mark.slow
def test_killing_the_last_dask_worker_ends_the_sweep_in_one_line_and_the_store_resumes(tmp_path):
    # a worker without a nanny: killed, nothing restarts it, and the cluster is left without any
    pytest.importorskip("dask.distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", address.rsplit(":", 1)[1], "--no-dashboard"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--no-nanny",
                                   "--nthreads", "1", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        store = tmp_path / "k.sqlite"
        timeout_s = 3.0
        command = [sys.executable, "-m", "offroad_mpc.cli", "sweep", "--store", str(store), "--downhill", "-47:-45",
                   "--uphill", "12:13", "-s", "open_loop_voltage", "--scheduler", address,
                   "--no-worker-timeout", str(timeout_s), "--quiet"]
        messages = tmp_path / "stderr.txt"
        sweeping = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=messages.open("w"))
        deadline = time.monotonic() + 120
        while not _stored(store) and sweeping.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sweeping.poll() is None, messages.read_text()
        before = len(_stored(store))
        assert 1 <= before < 6
        worker.kill()  # kill -9 of the last worker
        killed = time.monotonic()
        try:
            sweeping.wait(timeout=timeout_s + 30)
        except subprocess.TimeoutExpired:
            sweeping.kill()
            pytest.fail(f"the sweep did not end {timeout_s + 30:g} s after its last worker died: {messages.read_text()}")
        waited = time.monotonic() - killed
        error = messages.read_text()
        assert sweeping.returncode == 1, error
        lines = error.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in error, error
        assert f"no Dask worker for {timeout_s:g} s" in lines[0] and "run the same sweep again to resume" in lines[0]
        assert timeout_s <= waited < timeout_s + 15
        rows = _stored(store)
        assert len(rows) == len({key for key, _ in rows}) >= before  # nothing lost, nothing twice
        resumed = subprocess.run(command[:command.index("--scheduler")] + ["--workers", "1"], capture_output=True,
                                 text=True, timeout=300)
        assert resumed.returncode == 0, resumed.stderr
        rows_after = _stored(store)
        assert len(rows_after) == 6 and len({key for key, _ in rows_after}) == 6
        assert {key for key, _ in rows} <= {key for key, _ in rows_after}
        assert all(kind is None for _, kind in rows_after)
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.kill()
                process.wait(timeout=10)


def test_an_unreachable_scheduler_is_one_error_soon_and_leaves_no_store(tmp_path):
    pytest.importorskip("dask.distributed")
    store = tmp_path / "u.sqlite"
    started = time.monotonic()
    with pytest.raises(InputError, match="--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler"):
        sweep(SPEC, Scenario(), store, scheduler="tcp://127.0.0.1:9")
    assert time.monotonic() - started < 30
    assert not store.exists()


def test_two_sweeps_on_one_store_the_second_is_refused(tmp_path):
    store = tmp_path / "s.sqlite"
    with ResultStore(store, lock=True):
        with pytest.raises(InputError, match="another sweep is writing to this store"):
            sweep(SPEC, Scenario(), store, workers=1)


def test_a_store_holds_one_study(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_module, "run_case", _fake_case)
    monkeypatch.setenv("FAULTS_HEALED", "1")
    store = tmp_path / "s.sqlite"
    sweep(SPEC, Scenario(), store, workers=1)
    heavier = Scenario().with_changes(robot=Scenario().robot.replace(mass_kg=6.0))
    with pytest.raises(InputError, match=r"holds another study .*robot differ"):
        sweep(SPEC, heavier, store, workers=1)
    with ResultStore(store) as results:
        assert len(results.rows()) == 6
    # the grid, the schemes and the horizons may grow within one study
    wider = SPEC.model_copy(update={"uphill": AngleRange(start=11, stop=13)})
    assert sweep(wider, Scenario(), store, workers=1) == {"cases": 9, "already_stored": 6, "computed": 3, "failed": 0,
                                                          "lost": 0}


def _manifest_holds(directory: Path, unit: str) -> dict:
    manifest = parse_strict_json((directory / f"{unit}_manifest.json").read_text())
    for name, entry in manifest["files"].items():
        assert (directory / name).stat().st_size == entry["bytes"], name
    return manifest


def test_an_output_unit_replaces_the_previous_files_and_removes_its_stale_ones(tmp_path):
    with OutputUnit(tmp_path, "run") as unit:
        for name in ("a.csv", "b.csv", "summary.json"):
            atomic_write_text(unit.path(name), name)
        unit.commit()
    (tmp_path / "notes.txt").write_text("the user's own file\n")
    with OutputUnit(tmp_path, "run") as unit:
        atomic_write_text(unit.path("a.csv"), "again")
        atomic_write_text(unit.path("summary.json"), "again")
        unit.commit()
    manifest = _manifest_holds(tmp_path, "run")
    assert set(manifest["files"]) == {"a.csv", "summary.json"}
    assert not (tmp_path / "b.csv").exists() and (tmp_path / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "notes.txt", "run_manifest.json", "summary.json"]


def test_a_failed_output_unit_leaves_the_previous_files(tmp_path):
    with OutputUnit(tmp_path, "run") as unit:
        atomic_write_text(unit.path("a.csv"), "first")
        unit.commit()
    with pytest.raises(RuntimeError):
        with OutputUnit(tmp_path, "run") as unit:
            atomic_write_text(unit.path("a.csv"), "half")
            raise RuntimeError("killed")
    assert (tmp_path / "a.csv").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "run_manifest.json"]


def test_a_killed_run_leaves_the_previous_results_and_the_next_run_cleans_up(tmp_path):
    output = tmp_path / "out"
    command = [sys.executable, "-m", "offroad_mpc.cli", "run", "-s", "open_loop_voltage", "--output", str(output), "-q"]
    first = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    before = _manifest_holds(output, "run")
    process = subprocess.Popen([*command[:5], "pid_voltage", *command[6:]], stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while not list(output.glob(".run.partial-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert _manifest_holds(output, "run") == before  # nothing of the killed run is in place
    visible = sorted(p.name for p in output.iterdir() if not p.name.startswith("."))
    assert visible == sorted([*before["files"], "run_manifest.json"])
    again = subprocess.run([*command[:5], "pid_voltage", *command[6:]], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    after = _manifest_holds(output, "run")
    assert set(after["files"]) == {"pid_voltage.csv", "pid_voltage.png", "comparison.png", "summary.json", "sections.csv",
                                   "report.html"}
    assert sorted(p.name for p in output.iterdir()) == sorted([*after["files"], "run_manifest.json"])
    assert json.loads((output / "summary.json").read_text())["runs"][0]["scheme"] == "pid_voltage"
