"""The economic MPC on terrain it was not tuned on (issue 13): a seeded sample of the irregular
corpus and two cells of the slope grid, each against the crossability oracle and the certified
optimum. The full corpus and the 5 x 5 grid are `benchmarks/corpus.py` (and the slow test below)."""

import pytest

from offroad_mpc.core.scenario import Scenario, TerrainSpec
from offroad_mpc.sim.oracle import crossability
from offroad_mpc.studies import crossing_benchmark
from offroad_mpc.studies.corpus import corpus

WORST_OVER_OPTIMUM = 1.05
"""Issue 13's bound on the energy drawn to cross over the certified optimum, on every crossable road."""


def check(rows):
    summary = crossing_benchmark.summary(rows, ("economic_mpc",))
    # the optimum and the oracle (maximum effort in the plant) are independent: they must agree
    assert summary["disagreements"] == []
    assert summary["optimum_certified"] == sum(r["optimum_crossed"] for r in rows)
    ours = summary["economic_mpc"]
    assert ours["missed"] == [], ours
    assert ours["speed_limit_breaches"] == []
    assert ours["over_optimum_worst"] is None or ours["over_optimum_worst"] <= WORST_OVER_OPTIMUM, ours
    for row in rows:
        if row["crossable"]:
            # never below the optimum it is measured against (beyond the tracking tolerance)
            assert row["economic_mpc"]["over_optimum"] >= 0.995, row["case"]
    return summary


def test_economic_mpc_near_the_certified_optimum_on_unseen_roads():
    # two short-window entries, one a heavier robot whose climb is steeper than its stall gradeability,
    # and a rough ditch whose drop is ridden at the speed limit, where a command held for a control
    # period spans three grid steps (the smooth ditch-1-nominal was once ridden past the limit that
    # way and braked by plugging: 3.007 m/s, 1.47x the optimum; its optimum is not certified now: its
    # plans tracked in the plant exceed the limit by a few mm/s or cross 2.7 % above it); the longer
    # rough profiles are the slow test's
    chosen = {"staircase-up-1-nominal", "momentum-climb-1-m8", "rough-ditch-2-f0.04"}
    cases = [(entry.id, entry.scenario()) for entry in corpus() if entry.id in chosen]
    assert len(cases) == len(chosen)
    cases += [(f"ditch {d:g}/{u:g}", Scenario().with_changes(terrain=TerrainSpec(downhill_deg=d, uphill_deg=u)))
              for d, u in ((-11.75, 13.0), (0.0, 13.0))]
    rows = crossing_benchmark.run(cases, ("economic_mpc",), workers=1)
    summary = check(rows)
    by_case = {r["case"]: r for r in rows}
    # -11.75/13 is crossable only with the momentum of the drop; 0/13 (a 13 deg climb after a level
    # approach, beyond the 12.05 deg stall gradeability) is not, and the economic MPC must not try
    assert by_case["ditch -11.75/13"]["crossable"] and not by_case["ditch 0/13"]["crossable"]
    assert not by_case["ditch 0/13"]["economic_mpc"]["crossed"]
    assert summary["crossable"] >= 3


@pytest.mark.slow
def test_economic_mpc_on_the_whole_corpus():
    rows = crossing_benchmark.run([(entry.id, entry.scenario()) for entry in corpus()], ("economic_mpc",))
    check(rows)


def test_oracle_brakes_earlier_where_full_effort_breaks_the_limit():
    # an 8 kg robot on the corpus's first ditch: at full effort it crosses, but reaches 3.17 m/s on the
    # drop (the proportional brake at the limit is too late for its weight); braking earlier crosses
    # within the 3 m/s limit, as the optimum and the economic MPC do (benchmarks/corpus.py)
    entry = next(e for e in corpus() if e.id == "ditch-1-m8")
    oracle = crossability(entry.scenario())
    first = oracle.attempts[0]
    assert first.crossed and first.max_speed_mps > 3.0 * 1.01
    assert oracle.crossable and oracle.run_up_m == 0.0
    assert oracle.attempts[-1].max_speed_mps <= 3.0 * (1 + 1e-3)
