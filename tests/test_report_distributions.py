"""The campaign distributions of the study report (report/distributions.py) on SYNTHETIC records
whose rates and quantiles are known by construction (not results of the model)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from offroad_mpc.core.errors import InputError
from offroad_mpc.report.distributions import (
    MAX_LEVELS,
    RATE_BINS,
    Parameter,
    as_columns,
    campaign_page,
    distribution_sections,
    group_summary,
    rate_points,
    wilson_interval,
)
from offroad_mpc.report.study_html import study_page

sys.path.insert(0, str(Path(__file__).parent / "data"))
from synthetic_study import synthetic_rows  # noqa: E402

RANGES_M = (1.0, 2.0, 3.0, 4.0)


def synthetic_records(draws: int = 40) -> list[dict]:
    """Two schemes, four sensor ranges, ``draws`` draws each: economic_mpc crosses from 2 m of range
    on, pid_voltage in the first half of the draws at every range; the energy ratio of a crossing is
    1 + draw / draws (a run that did not cross has none); a parameter spread uniform in [0, 0.2]."""
    rng = np.random.default_rng(3)
    records = []
    for scheme in ("economic_mpc", "pid_voltage"):
        for sensor_range in RANGES_M:
            for draw in range(draws):
                crossed = sensor_range >= 2.0 if scheme == "economic_mpc" else draw < draws // 2
                records.append({"scheme": scheme, "sensor_range_m": sensor_range, "spread": float(rng.uniform(0, 0.2)),
                                "crossed": crossed, "energy_ratio": 1.0 + draw / draws if crossed else None,
                                "level": "low" if draw % 2 else "high"})
    return records


def test_wilson_interval_matches_scipy():
    for successes, trials in ((0, 10), (3, 10), (10, 10), (57, 80), (999, 1000)):
        expected = stats.binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
        low, high = wilson_interval(successes, trials)
        assert low == pytest.approx(expected.low, abs=1e-12) and high == pytest.approx(expected.high, abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_group_summary_of_records_and_of_columns():
    records = synthetic_records()
    columns = as_columns(records)
    assert group_summary(records, "energy_ratio") == group_summary(columns, "energy_ratio")
    by_group = {s["group"]: s for s in group_summary(records, "energy_ratio")}
    mpc, pid = by_group["economic_mpc"], by_group["pid_voltage"]
    assert (mpc["runs"], mpc["successes"], mpc["values"]) == (160, 120, 120)
    assert mpc["rate"] == 0.75 and pid["rate"] == 0.5
    # economic_mpc's values: 1 + k/40, k = 0..39, three times: median 1 + 19.5/40
    assert mpc["q50"] == pytest.approx(1 + 19.5 / 40) and mpc["mean"] == pytest.approx(1 + 19.5 / 40)
    # pid_voltage crosses in draws 0..19: values 1 + k/40, k = 0..19
    assert pid["q50"] == pytest.approx(1 + 9.5 / 40) and pid["values"] == 80
    assert pid["q05"] == pytest.approx(np.quantile(1 + np.arange(20) / 40, 0.05))
    # several columns name a group
    assert {s["group"] for s in group_summary(records, "energy_ratio", ("scheme", "level"))} == {
        "economic_mpc, high", "economic_mpc, low", "pid_voltage, high", "pid_voltage, low"}


def test_rate_against_a_parameter_per_level_and_per_bin():
    records = synthetic_records()
    mpc = [r for r in records if r["scheme"] == "economic_mpc"]
    points = rate_points([r["sensor_range_m"] for r in mpc], [r["crossed"] for r in mpc])
    assert [p["x"] for p in points] == list(RANGES_M)
    assert [p["rate"] for p in points] == [0.0, 1.0, 1.0, 1.0] and all(p["runs"] == 40 for p in points)
    assert points[0]["rate_low"] == 0.0 and points[0]["rate_high"] == pytest.approx(wilson_interval(0, 40)[1])
    # a continuous parameter: bins of equal count
    spread = rate_points([r["spread"] for r in mpc], [r["crossed"] for r in mpc])
    assert len({r["spread"] for r in mpc}) > MAX_LEVELS and len(spread) == RATE_BINS
    assert sum(p["runs"] for p in spread) == 160 and all(p["runs"] == 20 for p in spread)
    assert sum(p["successes"] for p in spread) == 120
    assert all(p["low_x"] <= p["x"] <= p["high_x"] for p in spread)


def test_bad_tables_are_refused_naming_the_column():
    with pytest.raises(InputError, match="column 'crossed' has 2 values"):
        as_columns({"scheme": ["a", "b", "c"], "crossed": [True, False]})
    with pytest.raises(InputError, match="no column 'energy_ratio'"):
        group_summary([{"scheme": "a", "crossed": True}], "energy_ratio")


def test_sections_render_into_the_study_page_and_a_page_of_their_own(tmp_path):
    records = synthetic_records()
    parameters = [Parameter("sensor_range_m", "sensor range", "m"), Parameter("spread", "parameter spread", "–")]
    sections, figures = distribution_sections(records, parameters=parameters, anchor="robustness")
    assert [s.anchor for s in sections] == ["robustness-summary", "robustness-values", "robustness-rate-sensor_range_m",
                                            "robustness-rate-spread"]
    assert 'id="robustness-table"' in sections[0].body  # the table before the plots
    histogram, by_range, by_spread = figures
    assert by_spread.layout.xaxis.title.text == "parameter spread [–]"
    assert {t.type for t in histogram.data} == {"bar", "box"}
    # every axis titled with its unit
    layout = histogram.layout
    assert layout.xaxis.title.text == layout.xaxis2.title.text == "energy drawn to cross / optimum [–]"
    assert layout.yaxis.title.text.endswith("[–]") and by_range.layout.xaxis.title.text == "sensor range [m]"
    assert by_range.layout.yaxis.title.text == "crossed rate [–]"
    # the drawn rates are the constructed ones
    mpc = next(t for t in by_range.data if t.name == "economic_mpc")
    assert list(mpc.x) == list(RANGES_M) and list(mpc.y) == [0.0, 1.0, 1.0, 1.0]
    # the histogram's shares of each group sum to one
    for trace in (t for t in histogram.data if t.type == "bar"):
        assert sum(trace.y) == pytest.approx(1.0)
    page_text, page_figures = campaign_page(records, parameters=parameters, intro="synthetic draws")
    assert len(page_figures) == 3
    assert page_text.index('id="distributions-table"') < page_text.index('id="distributions-plot-values"')
    path = tmp_path / "campaign.html"
    path.write_text(page_text)
    assert path.stat().st_size < 6_000_000


def test_the_study_page_takes_the_sections():
    rows = synthetic_rows()[:672]  # one group of the synthetic study
    sections, _ = distribution_sections(synthetic_records(), anchor="robustness")
    text, _ = study_page(rows, extra_sections=sections)
    assert text.index('id="overview"') < text.index('id="robustness-summary"') < text.index('id="robustness-values"')
