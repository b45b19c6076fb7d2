"""The parametric study: resumable store (kill -9), Dask equality, the quintic fit, study files."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.studies.fit import TERMS, fit_quintic, table_5_1
from offroad_mpc.studies.store import ResultStore
from offroad_mpc.studies.sweep import AngleRange, StudySpec, cases, sweep

SMALL = StudySpec(downhill=AngleRange(start=-47, stop=-11.75, step=11.75), uphill=AngleRange(start=0, stop=13, step=6.5),
                  schemes=["pid_voltage", "optimum"], horizons_s=[4.0])


def summaries(path):
    with ResultStore(path) as store:
        return {row["hash"]: row["summary"] for row in store.rows()}


def test_sweep_is_resumable_and_never_duplicates(tmp_path):
    path = tmp_path / "s.sqlite"
    first = sweep(SMALL, Scenario(), path, workers=1)
    assert first == {"cases": 24, "already_stored": 0, "computed": 24, "failed": 0, "lost": 0}
    again = sweep(SMALL, Scenario(), path, workers=1)
    assert again["computed"] == 0 and again["already_stored"] == 24
    rows = summaries(path)
    assert len(rows) == 24
    # a scheme grid over more horizons adds only the missing rows
    wider = StudySpec(**{**SMALL.model_dump(), "schemes": ["pid_voltage", "optimum", "economic_mpc"], "horizons_s": [4.0]})
    assert sweep(wider, Scenario(), path, workers=2)["computed"] == 12


def test_kill_minus_9_loses_only_runs_in_flight(tmp_path):
    path = tmp_path / "k.sqlite"

    def sweep_command(store):
        return [sys.executable, "-m", "offroad_mpc.cli", "sweep", "--downhill=-47:0:4.7", "--uphill=0:13:13",
                "--schemes", "pid_voltage", "--store", str(store), "--workers", "1", "-q"]

    command = sweep_command(path)
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        time.sleep(0.5)
        if path.exists() and len(summaries(path)) >= 4:
            break
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    partial = summaries(path)
    assert 0 < len(partial) < 22
    finished = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr
    resumed = summaries(path)
    assert len(resumed) == 22  # 11 downhill x 2 uphill, each once
    clean = tmp_path / "clean.sqlite"
    assert subprocess.run(sweep_command(clean), timeout=600).returncode == 0
    assert resumed == summaries(clean)  # bit for bit
    for key, summary in partial.items():
        assert resumed[key] == summary


def test_dask_local_cluster_gives_the_local_results(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    local = tmp_path / "local.sqlite"
    remote = tmp_path / "dask.sqlite"
    spec = StudySpec(**{**SMALL.model_dump(), "schemes": ["pid_voltage"]})
    sweep(spec, Scenario(), local, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            counts = sweep(spec, Scenario(), remote, scheduler=client)
    assert counts["computed"] == len(cases(spec, Scenario()))
    assert summaries(local) == summaries(remote)


def test_a_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    import offroad_mpc.studies.sweep as sweep_module

    real = sweep_module.run_scheme

    def run_scheme(scenario, scheme):
        if scheme == "economic_mpc":
            raise RuntimeError("planner exploded")
        return real(scenario, scheme)

    monkeypatch.setattr(sweep_module, "run_scheme", run_scheme)
    scenario = Scenario().with_changes(schemes={"pid_voltage": {"kp": 1.0}})
    spec = StudySpec(downhill=AngleRange(start=-47, stop=-47), uphill=AngleRange(start=13, stop=13),
                     schemes=["economic_mpc", "pid_voltage"], horizons_s=[4.0])
    counts = sweep(spec, scenario, tmp_path / "f.sqlite", workers=1)
    assert counts["failed"] == 1 and counts["computed"] == 2
    with ResultStore(tmp_path / "f.sqlite") as store:
        failed = [r for r in store.rows() if r["error"]]
    assert failed[0]["scheme"] == "economic_mpc" and "planner exploded" in failed[0]["error"]
    # a stored error is the run's result: the next sweep does not run it again
    assert sweep(spec, scenario, tmp_path / "f.sqlite", workers=1)["computed"] == 0


def test_bad_scheme_settings_are_refused_before_any_case(tmp_path):
    scenario = Scenario().with_changes(schemes={"economic_mpc": {"dx_m": 5.0}})
    spec = StudySpec(downhill=AngleRange(start=-47, stop=-47), uphill=AngleRange(start=13, stop=13),
                     schemes=["economic_mpc"], horizons_s=[4.0])
    with pytest.raises(InputError, match="schemes.economic_mpc.dx_m: unknown field"):
        sweep(spec, scenario, tmp_path / "f.sqlite", workers=1)
    assert not (tmp_path / "f.sqlite").exists()


def test_fit_recovers_a_synthetic_quintic():
    rng = np.random.default_rng(4)
    truth = {(i, j): rng.normal() * 10.0 ** (-(i + j)) for i, j in TERMS}
    up, down = np.meshgrid(np.linspace(0, 13, 14), np.linspace(-47, 0, 48))
    up, down = up.ravel(), down.ravel()
    energy = sum(c * up**i * down**j for (i, j), c in truth.items())
    exact = fit_quintic(up, down, energy)
    for key, value in truth.items():
        assert exact.coefficients[key] == pytest.approx(value, rel=1e-6, abs=1e-12)
    noisy = fit_quintic(up, down, energy + rng.normal(0, 0.01, len(energy)))
    assert noisy.rmse == pytest.approx(0.01, rel=0.1)
    assert np.max(np.abs(noisy.evaluate(up, down) - energy)) < 0.02


def test_fit_statistics_match_a_direct_computation():
    rng = np.random.default_rng(1)
    up = rng.uniform(0, 13, 30)
    down = rng.uniform(-47, 0, 30)
    energy = 3 + 0.2 * up - 0.05 * down + rng.normal(0, 0.3, 30)
    result = fit_quintic(up, down, energy)
    # by hand: least squares on the raw monomials, SSE, SST, v = n - m (thesis 5.5)
    basis = np.column_stack([up**i * down**j for i, j in TERMS])
    coefficients = np.linalg.lstsq(basis, energy, rcond=None)[0]
    sse = float(np.sum((energy - basis @ coefficients) ** 2))
    sst = float(np.sum((energy - energy.mean()) ** 2))
    n, m = 30, 21
    assert result.sse == pytest.approx(sse, rel=1e-6)
    assert result.r_squared == pytest.approx(1 - sse / sst, rel=1e-9)
    assert result.adjusted_r_squared == pytest.approx(1 - sse * (n - 1) / (sst * (n - m)), rel=1e-6)
    assert result.rmse == pytest.approx(np.sqrt(sse / (n - m)), rel=1e-6)
    markdown, csv = table_5_1({"test": result})
    assert markdown.splitlines()[2].startswith("| a_0,0 |") and "Adjusted R2" in csv


def test_too_few_points_for_a_quintic():
    with pytest.raises(InputError, match="21 coefficients"):
        fit_quintic(np.arange(10.0), np.arange(10.0), np.arange(10.0))


@pytest.mark.parametrize(
    "toml, needle",
    [
        ("[study]\nschemes = ['fuzzy']\n", "unknown"),
        ("[study]\ndownhill = {start = 5, stop = 10}\n", "downhill: angles must be <= 0"),
        ("[study]\nhorizons_s = [0]\n", "horizon"),
        ("[study]\nhorizon_schemes = ['pid_voltage']\n", "horizon_schemes: 'pid_voltage' has no prediction horizon"),
        ("[study]\nuphill = {start = 0, stop = 13, step = -1}\n", "study.uphill.step"),
        ("[study]\ncolour = 'red'\n", "study.colour: unknown field"),
        ("[study\n", "not valid TOML"),
    ],
)
def test_bad_study_files_are_refused(tmp_path, toml, needle):
    path = tmp_path / "study.toml"
    path.write_text(toml)
    with pytest.raises(InputError, match=needle):
        StudySpec.load(path)


def test_report_of_a_small_study(tmp_path):
    from offroad_mpc.report.study_report import failure_map, write_report

    path = tmp_path / "r.sqlite"
    spec = StudySpec(**{**SMALL.model_dump(), "schemes": ["pid_voltage", "economic_mpc"], "horizons_s": [4.0, 8.0],
                        "horizon_schemes": ["economic_mpc"]})
    sweep(spec, Scenario(), path, workers=2)
    with ResultStore(path) as store:
        rows = store.rows()
    report = write_report(rows, tmp_path / "report")
    text = report.read_text()
    assert "## pid_voltage" in text and "## economic_mpc 8 s" in text
    assert (tmp_path / "report" / "study_horizon.png").exists()
    grid = failure_map(rows, "pid_voltage")
    assert grid.splitlines()[0].startswith("down \\ up") and ("X" in grid or "." in grid)
    # the HTML page of the same store: the heat map of each group is its runs' outcomes
    from offroad_mpc.report.study_html import study_page, write_study_html

    page = write_study_html(rows, tmp_path / "report" / "study_report.html")
    assert page.stat().st_size < 10_000_000 and 'id="plot-failures"' in page.read_text()
    _, figures = study_page(rows)
    maps = {t.name: t for f in figures for t in f.data if t.type == "heatmap"}
    assert set(maps) == {"pid_voltage", "economic_mpc 4 s", "economic_mpc 8 s"}
    for row in rows:
        label = row["scheme"] if row["horizon_s"] is None else f"{row['scheme']} {row['horizon_s']:g} s"
        heat = maps[label]
        cell = heat.z[list(heat.y).index(row["downhill_deg"])][list(heat.x).index(row["uphill_deg"])]
        assert cell == (2 if row["error"] else 0 if row["summary"]["crossed"] else 1)


def _blas_threads() -> int:
    from threadpoolctl import threadpool_info

    return max((info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"), default=1)


def test_runs_in_workers_and_inline_use_one_blas_thread():
    # two workers with threaded BLAS on two cores fight over them (docs/study.md)
    from offroad_mpc.core.workers import single_blas_thread, worker_pool

    with worker_pool(1) as pool:
        assert pool.submit(_blas_threads).result() == 1
    with single_blas_thread():
        assert _blas_threads() == 1


def test_the_default_study_is_the_issues_grid():
    # 48 x 14 one-degree grid; PID-V and the economic MPC once, MPC-V at the six horizons with free
    # moves (m = p) at every horizon
    from offroad_mpc.studies.sweep import cases

    spec = StudySpec()
    runs = cases(spec, Scenario())
    assert len(runs) == 48 * 14 * 8
    per_scheme = {}
    for _, case, data in runs:
        per_scheme.setdefault((case["scheme"], case["horizon_s"]), []).append(data)
    assert sorted(per_scheme) == sorted([("pid_voltage", None), ("economic_mpc", None)]
                                        + [("mpc_voltage", h) for h in (4.0, 6.0, 8.0, 12.0, 16.0, 18.0)])
    longest = per_scheme[("mpc_voltage", 18.0)][0]["schemes"]["mpc_voltage"]
    assert longest["horizon_steps"] == 900 and "blocking_steps" not in longest
