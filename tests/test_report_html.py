"""The interactive HTML reports: ``report.html`` of a default run and ``study_report.html`` of a study.

The numbers of the page are those of ``summary.json`` (read from both files); the page is
self-contained and small enough; and, in a real headless Chromium (Debian's, driven by Playwright),
it loads with the network blocked and without console errors, every plot renders, the legend toggles
a scheme, zoom is linked across the ten panels, the table sorts, and a screenshot is saved.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path

import pytest

from offroad_mpc.core.scenario import Scenario
from offroad_mpc.report.distributions import Parameter, write_campaign_html
from offroad_mpc.report.html import BASIC_TRACES, bundle_version, library
from offroad_mpc.report.render import route_map_of
from offroad_mpc.report.run_report import run_report
from offroad_mpc.report.study_html import study_page
from offroad_mpc.sim.runner import run_schemes
from offroad_mpc.studies.fit import TERMS, fits_from_rows

sys.path.insert(0, str(Path(__file__).parent / "data"))
sys.path.insert(0, str(Path(__file__).parent))
from synthetic_study import synthetic_rows  # noqa: E402

MB = 1_000_000
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def cli(*arguments):
    return subprocess.run([sys.executable, "-m", "offroad_mpc.cli", *arguments], capture_output=True, text=True, timeout=600,
                          check=False)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """``offroad-mpc run`` with the default scenario: every scheme and the optimum."""
    output = tmp_path_factory.mktemp("default_run")
    started = time.perf_counter()
    result = cli("run", "--output", str(output), "-q")
    assert result.returncode == 0, result.stderr
    print(f"default run with its report: {time.perf_counter() - started:.1f} s")
    return output


class Cells(HTMLParser):
    """Every ``td`` of the tables with ``data-key``: (table id, row key, column key) -> (data-value, text)."""

    def __init__(self):
        super().__init__()
        self.cells, self.table, self.row, self.cell, self.text = {}, None, None, None, ""

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self.table = attrs.get("id")
        elif tag == "tr":
            self.row = attrs.get("data-row")
        elif tag == "td" and "data-key" in attrs:
            self.cell, self.text = (attrs["data-key"], attrs["data-value"]), ""

    def handle_data(self, data):
        if self.cell:
            self.text += data

    def handle_endtag(self, tag):
        if tag == "td" and self.cell:
            key, value = self.cell
            self.cells[(self.table, self.row, key)] = (value, self.text.replace("✓", "").replace("✗", "").strip())
            self.cell = None


def cells_of(path: Path) -> dict:
    parser = Cells()
    parser.feed(path.read_text())
    return parser.cells


def same(value, data_value: str) -> bool:
    """A summary.json value and the exact value a cell keeps."""
    if value is None:
        return data_value == ""
    if isinstance(value, bool):
        return data_value == ("1" if value else "0")
    if isinstance(value, (int, float)):
        return float(data_value) == value
    return data_value == str(value)


def shown(value) -> str:
    """What a summary cell shows: numbers with two decimals, booleans as yes / no, none as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def test_report_numbers_equal_summary_json(default_run):
    summary = json.loads((default_run / "summary.json").read_text())
    cells = cells_of(default_run / "report.html")
    table = {(row, key): cell for (tid, row, key), cell in cells.items() if tid == "summary-table"}
    assert {row for row, _ in table} == {run["scheme"] for run in summary["runs"]}
    keys = {key for _, key in table}
    assert {"crossed", "practicable", "energy_drawn_to_cross_J", "energy_drawn_to_cross_over_optimum", "energy_J",
            "energy_drawn_J", "peak_power_W", "crossing_time_s"} <= keys
    for run in summary["runs"]:
        for key in keys:
            data_value, text = table[(run["scheme"], key)]
            assert same(run[key], data_value), (run["scheme"], key, run[key], data_value)
            assert text == shown(run[key]), (run["scheme"], key, text)
    ledger = {(row, key): cell for (tid, row, key), cell in cells.items() if tid == "ledger-table"}
    with_ledger = [run for run in summary["runs"] if run["energy_balance_J"]]
    assert {row for row, _ in ledger} == {run["scheme"] for run in with_ledger} and len(with_ledger) == 8
    for run in with_ledger:
        for key, value in run["energy_balance_J"].items():
            assert float(ledger[(run["scheme"], key)][0]) == value
        assert float(ledger[(run["scheme"], "regenerated_J")][0]) >= -1e-9


def test_report_is_self_contained_and_small(default_run):
    page = (default_run / "report.html").read_text()
    size = (default_run / "report.html").stat().st_size
    print(f"report.html of the default run: {size / MB:.2f} MB")
    assert size <= 5 * MB
    assert "<script src" not in page and "<link" not in page
    # the text alternative (the summary table) comes before the first plot
    assert page.index('id="summary-table"') < page.index('class="plotly-graph-div"')
    assert library(full=False) in page  # the plotly.js bundle itself, embedded
    # the CSVs keep every logged sample; the page draws at most ~1400 points a trace
    assert len((default_run / "mpc_voltage.csv").read_text().splitlines()) == 2802


def test_the_basic_bundle_is_the_plotly_javascript_of_the_installed_plotly():
    # the vendored bundle is plotly.js's basic build of the same major version as the full bundle
    # the plotly package ships (the figure JSON is written for that version)
    basic, full = bundle_version(library(full=False)), bundle_version(library(full=True))
    assert basic.split(".")[0] == full.split(".")[0], (basic, full)


def short_run(schemes, seconds, **changes):
    """A run of ``seconds`` of the schemes on the default scenario with ``changes``: scenario, road,
    results and the summary document a run writes."""
    scenario = Scenario().with_changes(**changes) if changes else Scenario()
    scenario = scenario.with_changes(simulation={**scenario.simulation.model_dump(), "duration_s": seconds, "window_s": seconds})
    road = scenario.build_terrain()
    results = run_schemes(scenario, schemes)
    document = {"scenario": scenario.to_dict(road), "runs": [r.summary.to_record() for r in results]}
    return scenario, road, results, document


def test_run_report_uses_only_trace_types_of_the_basic_bundle():
    scenario, road, results, document = short_run(["open_loop_voltage", "pid_voltage"], 3.0)
    text, figures = run_report(document, results, road)
    assert {t.type for f in figures for t in f.data} <= BASIC_TRACES
    assert len(figures) == 3 and 'id="summary-table"' in text
    # each scheme is one legend group: the legend toggles it in every panel
    panels = figures[1]
    groups = {t.legendgroup for t in panels.data}
    assert groups == {"open_loop_voltage", "pid_voltage"}
    assert sum(t.showlegend is not False for t in panels.data) == 2
    # display decimation: at most 1400 points of each 12 000-sample signal, the peaks kept
    voltage = next(t for t in panels.data if t.legendgroup == "pid_voltage" and t.yaxis == "y6")
    signal = results[1].signals["armature_voltage_V"]
    assert len(voltage.y) <= 1402 < len(signal)
    assert max(voltage.y) == pytest.approx(signal.max(), rel=1e-6) and min(voltage.y) == pytest.approx(signal.min(), rel=1e-6)


def untitled_axes(figure) -> list[str]:
    """The axes of a figure with no title carrying a unit ``[...]``: an axis may go without one only
    where it shares (``matches``) an axis that has one, or shows categories (the ledger's sides)."""
    layout = figure.layout.to_plotly_json()
    axes = {key: value for key, value in layout.items() if key.startswith(("xaxis", "yaxis"))}
    categorical = {f"{t.xaxis or 'x'}" for t in figure.data if t.type == "bar" and t.x is not None and isinstance(t.x[0], str)}
    missing = []
    for key, axis in axes.items():
        name = key.replace("axis", "")
        title = (axis.get("title") or {}).get("text") or ""
        shared = axis.get("matches")
        if "[" in title and title.endswith("]"):
            continue
        if shared and "[" in ((axes.get(f"{shared[0]}axis{shared[1:]}") or {}).get("title") or {}).get("text", ""):
            continue
        if name in categorical:
            continue
        missing.append(key)
    for scene in (key for key in layout if key.startswith("scene")):
        missing += [f"{scene}.{a}" for a in ("xaxis", "yaxis", "zaxis")
                    if "[" not in ((layout[scene].get(a) or {}).get("title") or {}).get("text", "")]
    return missing


def test_every_plot_has_axis_titles_with_units():
    scenario, road, results, document = short_run(["pid_voltage", "mpc_current"], 2.0)
    _, figures = run_report(document, results, road)
    _, study = study_page(synthetic_rows())
    for figure in [*figures, *study]:
        assert untitled_axes(figure) == [], figure.layout.title.text


def test_ledger_shows_slip_where_modelled():
    scenario, road, results, document = short_run(["pid_voltage"], 2.0)
    record = document["runs"][0]
    text, figures = run_report({"scenario": scenario.to_dict(road), "runs": [record]}, results, road)
    assert "Slip is not modelled" in text and not any(t.name == "wheel slip" for t in figures[-1].data)
    # a plant that models slip puts its loss in the ledger: drawn as its own stacked term (a record
    # made up for the test: the ledger's electrical input is kept, the rolling loss split in two)
    terms = record["energy_balance_J"]
    slipped = {**record, "energy_balance_J": {**terms, "rolling_loss_J": 0.75 * terms["rolling_loss_J"],
                                              "slip_loss_J": 0.25 * terms["rolling_loss_J"],
                                              "tyre_hysteresis_loss_J": 0.0}}
    text, figures = run_report({"scenario": scenario.to_dict(road), "runs": [slipped]}, results, road)
    ledger = figures[-1]
    slip = next(t for t in ledger.data if t.name == "wheel slip")
    assert slip.y[0] == slipped["energy_balance_J"]["slip_loss_J"] and list(slip.x) == ["uses"]
    assert any(t.name == "tyre hysteresis loss" for t in ledger.data)  # a loss the report does not know yet
    assert "Wheel slip is modelled" in text
    uses = sum(t.y[0] for t in ledger.data if t.x[0] == "uses")
    sources = sum(t.y[0] for t in ledger.data if t.x[0] == "sources")
    assert uses == pytest.approx(sources, abs=1e-6 * sources + abs(terms["residual_J"]) * 1.01)


def test_no_report(tmp_path):
    result = cli("run", "--scheme", "open_loop_voltage", "--duration", "2", "--no-figures", "--no-report", "-q",
                 "--output", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "summary.json").exists() and not (tmp_path / "report.html").exists()


def test_study_report_of_the_default_grid_is_small_and_carries_table_5_1(tmp_path):
    rows = synthetic_rows()
    assert len(rows) == 5376
    text, figures = study_page(rows)
    path = tmp_path / "study_report.html"
    path.write_text(text)
    print(f"study_report.html of a synthetic 5376-run study: {path.stat().st_size / MB:.2f} MB")
    assert path.stat().st_size <= 10 * MB
    assert text.index('id="overview-table"') < text.index('class="plotly-graph-div"')
    assert {t.type for f in figures for t in f.data} >= {"surface", "scatter3d", "heatmap", "scatter"}
    cells = cells_of(path)
    fits, _ = fits_from_rows(rows)
    for label, fit in fits.items():
        for i, j in TERMS:
            assert float(cells[("table-5-1", f"a_{i},{j}", label)][0]) == fit.coefficients[(i, j)]
        assert float(cells[("table-5-1", "R²", label)][0]) == fit.r_squared
        members = [r for r in rows if (r["scheme"] if r["horizon_s"] is None else f"{r['scheme']} {r['horizon_s']:g} s") == label]
        crossed = sum(1 for r in members if r["summary"] and r["summary"]["crossed"])
        assert int(cells[("overview-table", label, "crossed")][0]) == crossed
        assert int(cells[("overview-table", label, "errors")][0]) == sum(1 for r in members if r["error"])


# --- in a real browser ---------------------------------------------------------------------------


def chromium_path() -> str | None:
    """Debian's Chromium (``OFFROAD_MPC_CHROMIUM`` overrides): the browser the tests drive."""
    for candidate in (os.environ.get("OFFROAD_MPC_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium context with a fresh profile and the network blocked (only ``file:``)."""
    executable = chromium_path()
    if executable is None:
        pytest.skip("no Chromium on this machine (/usr/bin/chromium): install Debian's package chromium, as .ci/run does")
    sync_api = pytest.importorskip("playwright.sync_api", reason="the Python package playwright is not installed (test extra)")
    with sync_api.sync_playwright() as playwright, tempfile.TemporaryDirectory() as profile:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=executable, args=CHROMIUM_FLAGS, headless=True, offline=True,
            viewport={"width": 1400, "height": 1000})
        yield context
        context.close()


class Page:
    """A page opened in the browser with its console errors and every request it made."""

    def __init__(self, context, path: Path):
        self.page = context.new_page()
        self.errors, self.requests = [], []
        self.page.on("console", lambda message: self.errors.append(message.text) if message.type == "error" else None)
        self.page.on("pageerror", lambda error: self.errors.append(str(error)))

        def route(route):
            self.requests.append(route.request.url)
            if route.request.url.startswith("file:"):
                route.continue_()
            else:
                route.abort()

        self.page.route("**/*", route)
        started = time.perf_counter()
        self.page.goto(path.as_uri())
        self.page.wait_for_function("Array.from(document.querySelectorAll('.plotly-graph-div'))"
                                    ".every(d => d.classList.contains('js-plotly-plot') && d._fullLayout)", timeout=60_000)
        self.load_s = time.perf_counter() - started

    def evaluate(self, script, argument=None):
        return self.page.evaluate(script, argument)


RENDERED = """() => Array.from(document.querySelectorAll('.plotly-graph-div')).map(d => ({
    id: d.id, traces: d._fullData.length, types: Array.from(new Set(d._fullData.map(t => t.type))),
    svg: d.querySelectorAll('svg.main-svg').length,
    drawn: d.querySelectorAll('.scatterlayer .trace path.js-line, .barlayer .point path, .heatmaplayer image').length,
    canvas: Array.from(d.querySelectorAll('canvas')).filter(c => c.width > 0 && c.height > 0).length}))"""


def test_run_report_in_chromium(browser, default_run):
    summary = json.loads((default_run / "summary.json").read_text())
    view = Page(browser, default_run / "report.html")
    print(f"report.html loaded and drawn in Chromium in {view.load_s:.2f} s")
    assert view.errors == []
    assert view.requests == [(default_run / "report.html").as_uri()]  # JavaScript from the file only
    plots = view.evaluate(RENDERED)
    assert [p["id"] for p in plots] == ["plot-profile", "plot-panels", "plot-ledger"]
    for plot in plots:
        assert plot["svg"] > 0 and plot["traces"] > 0 and plot["drawn"] > 0, plot
        assert set(plot["types"]) <= BASIC_TRACES
    # a legend click hides pid_voltage in all ten panels, a second one shows it again
    def visible_lines():
        return view.evaluate("() => document.querySelectorAll('#plot-panels .scatterlayer .trace path.js-line').length")
    hidden = ("n => document.getElementById('plot-panels')._fullData"
              ".filter(t => t.legendgroup === 'pid_voltage' && t.visible === 'legendonly').length === n")
    before = visible_lines()
    entry = view.page.locator("#plot-panels .legend .traces", has_text="pid_voltage").filter(has_not_text="tuned")
    entry.locator(".legendtoggle").click()
    view.page.wait_for_function(hidden, arg=10, timeout=5000)  # a click acts once the double-click delay has passed
    assert visible_lines() == before - 10
    entry.locator(".legendtoggle").click()
    view.page.wait_for_function(hidden, arg=0, timeout=5000)
    assert visible_lines() == before
    # zoom by dragging across panel (a): every panel's time axis follows
    box = view.page.locator("#plot-panels .draglayer .xy .nsewdrag").bounding_box()
    y = box["y"] + box["height"] / 2
    view.page.mouse.move(box["x"] + 0.3 * box["width"], y)
    view.page.mouse.down()
    view.page.mouse.move(box["x"] + 0.5 * box["width"], y + 2, steps=8)
    view.page.mouse.up()
    linked = ("() => { const l = document.getElementById('plot-panels')._fullLayout;"
              " const r = [1,2,3,4,5,6,7,8,9,10].map(i => l['xaxis' + (i > 1 ? i : '')].range);"
              " return r.every(x => x[0] === r[0][0] && x[1] === r[0][1]) && r[0][1] - r[0][0] < 0.3 * 14 ? r : null; }")
    view.page.wait_for_function(linked, timeout=5000)
    # hover reads the values out
    view.page.mouse.move(box["x"] + 0.4 * box["width"], y)
    view.page.wait_for_function("() => document.querySelector('#plot-panels .hoverlayer').textContent.includes('pid_voltage')",
                                timeout=5000)
    # the ledger drawn is summary.json's
    copper = view.evaluate("() => Object.fromEntries(document.getElementById('plot-ledger').data"
                           ".filter(t => t.name.startsWith('copper')).map(t => [t.xaxis, t.y[0]]))")
    expected = [run["energy_balance_J"]["copper_loss_J"] for run in summary["runs"] if run["energy_balance_J"]]
    assert sorted(copper.values()) == pytest.approx(sorted(expected), rel=1e-12)
    # the table sorts by a column (numbers as numbers, empty cells last)
    view.page.locator("#summary-table th button", has_text="drawn to cross").click()
    order = view.evaluate("() => Array.from(document.querySelectorAll('#summary-table tbody tr')).map(r => r.dataset.row)")
    crossed = sorted((run["energy_drawn_to_cross_J"], run["scheme"]) for run in summary["runs"] if run["crossed"])
    assert order[:len(crossed)] == [name for _, name in crossed]
    screenshot = default_run / "report_screenshot.png"
    view.page.locator("#plot-panels .legend").scroll_into_view_if_needed()
    view.page.screenshot(path=str(screenshot), full_page=True)
    print(f"screenshot: {screenshot}")
    assert screenshot.stat().st_size > 50_000
    view.page.close()


def test_study_report_in_chromium(browser, tmp_path):
    path = tmp_path / "study_report.html"
    path.write_text(study_page(synthetic_rows())[0])
    view = Page(browser, path)
    print(f"study_report.html (synthetic 5376 runs) loaded and drawn in Chromium in {view.load_s:.2f} s")
    assert view.errors == []
    assert view.requests == [path.as_uri()]
    plots = {p["id"]: p for p in view.evaluate(RENDERED)}
    assert set(plots) == {"plot-horizon", "plot-surfaces", "plot-failures"}
    assert plots["plot-surfaces"]["canvas"] > 0 and "surface" in plots["plot-surfaces"]["types"]
    assert plots["plot-failures"]["drawn"] == 8 and plots["plot-horizon"]["drawn"] > 0
    # the menu switches the surface shown
    view.page.locator("#plot-surfaces .updatemenu-header").click()
    view.page.locator("#plot-surfaces .updatemenu-dropdown-button", has_text="mpc_voltage 8 s").click()
    shown = ("() => document.getElementById('plot-surfaces')._fullData.filter(t => t.visible === true).map(t => t.name)"
             ".join() === 'mpc_voltage 8 s: fitted quintic,mpc_voltage 8 s: runs that crossed'")
    view.page.wait_for_function(shown, timeout=5000)
    view.page.screenshot(path=str(tmp_path / "study_screenshot.png"), full_page=True)
    assert view.errors == []
    view.page.close()


def test_dem_route_report_in_chromium(browser, tmp_path):
    scenario, road, results, document = short_run(["pid_voltage"], 3.0, terrain={"name": "dem:jacksboro"})
    path = tmp_path / "report.html"
    path.write_text(run_report(document, results, road, route=route_map_of(scenario, road))[0])
    view = Page(browser, path)
    assert view.errors == [] and view.requests == [path.as_uri()]
    plots = {p["id"]: p for p in view.evaluate(RENDERED)}
    assert set(plots) == {"plot-profile", "plot-map", "plot-panels", "plot-ledger"}
    assert all(p["drawn"] > 0 and p["svg"] > 0 for p in plots.values()), plots
    # the hillshade is drawn behind the path: an SVG image with the embedded PNG, a non-empty size
    image = view.evaluate("() => { const i = document.querySelector('#plot-map .imagelayer image');"
                          " const b = i && i.getBBox(); return b ? [b.width, b.height] : null; }")
    assert image is not None and min(image) > 100
    view.page.locator("#plot-map").scroll_into_view_if_needed()
    view.page.screenshot(path=str(tmp_path / "map_screenshot.png"))
    view.page.close()


def test_campaign_page_in_chromium(browser, tmp_path):
    from test_report_distributions import synthetic_records

    records = synthetic_records()
    path = tmp_path / "campaign.html"
    write_campaign_html(path, records, parameters=[Parameter("sensor_range_m", "sensor range", "m")])
    view = Page(browser, path)
    assert view.errors == [] and view.requests == [path.as_uri()]
    plots = {p["id"]: p for p in view.evaluate(RENDERED)}
    assert set(plots) == {"distributions-plot-values", "distributions-plot-rate-sensor_range_m"}
    boxes = view.evaluate("() => document.querySelectorAll('#distributions-plot-values .boxlayer .trace').length")
    assert boxes == 2 and plots["distributions-plot-values"]["drawn"] > 0
    assert plots["distributions-plot-rate-sensor_range_m"]["drawn"] == 2
    view.page.close()
