"""What a person sees in the terminal: the run table at 80 columns, units in help texts, the
version, choice lists, progress with rate and ETA."""

from __future__ import annotations

import io
import re
import time

import pytest
import typer
from rich.console import Console

from offroad_mpc import __version__, cli
from offroad_mpc.report import console as console_module
from offroad_mpc.report.console import progress_bar, summary_table
from offroad_mpc.control.controllers.schemes import SCHEMES
from offroad_mpc.sim.runner import KNOWN_SCHEMES
from offroad_mpc.studies.fit import METRICS
from offroad_mpc.studies.sweep import KNOWN as STUDY_SCHEMES


def _records() -> list[dict]:
    """A record per scheme with energies of every magnitude the tool prints (and a missing one)."""
    energies = [302.123, -147.234, 3.921, 1234.5, 0.004, 29.0, 81.549, 16.8, 8.1, 2.95]
    records = []
    for number, name in enumerate(KNOWN_SCHEMES):
        energy = energies[number % len(energies)]
        records.append({"scheme": name, "crossed": number % 3 != 0, "crossing_time_s": 3.25 + number,
                        "energy_J": energy, "energy_drawn_J": abs(energy) + 10.0,
                        "energy_drawn_to_cross_J": None if number % 3 == 0 else abs(energy) + 5.0,
                        "energy_drawn_to_cross_over_optimum": 1.35, "max_speed_mps": 5.91})
    return records


def test_the_run_table_fits_80_columns_with_every_scheme_and_energy_intact():
    screen = Console(width=80, file=io.StringIO(), record=True, color_system=None)
    title = "ditch: 1.2 m @ 0 deg, 1.5 m @ -47 deg, 1.1 m @ 13 deg, 0.5 m @ 0 deg - position-indexed road, window 14 s"
    screen.print(summary_table(_records(), title))
    text = screen.export_text()
    assert max(len(line) for line in text.splitlines()) <= 80
    assert "…" not in text
    for record in _records():
        row = next(line for line in text.splitlines() if line.startswith(record["scheme"] + " "))
        assert f"{record['energy_J']:.2f}" in row and f"{record['energy_drawn_J']:.2f}" in row
    for unit in ("[s]", "[J]", "[m/s]"):
        assert unit in text


def test_the_wide_table_has_every_column():
    screen = Console(width=250, file=io.StringIO(), record=True, color_system=None)
    screen.print(summary_table(_records(), "t", wide=True))
    text = screen.export_text()
    for label in ("peak P [W]", "practicable", "x end [m]", "stalled"):
        assert label in text


def _status(arguments: list[str]) -> int:
    """Exit status of the command line (0 when it returns)."""
    try:
        cli.main(arguments)
    except SystemExit as exit_:
        return exit_.code or 0
    return 0


def _help(arguments: list[str], capsys) -> str:
    assert _status([*arguments, "--help"]) == 0
    return " ".join(capsys.readouterr().out.split())


def _commands() -> list[str]:
    group = typer.main.get_command(cli.app)
    return sorted(group.commands)


CHOICES = {
    "run": (*KNOWN_SCHEMES, "position", "time", "rig-47-13", "rig-30"),
    "sweep": (*STUDY_SCHEMES, "mpc_voltage", "economic_mpc"),
    "fit": METRICS, "report": METRICS, "schedule": tuple(SCHEMES), "synthesize-log": tuple(SCHEMES),
}
"""The choice lists each command's help must show."""


@pytest.mark.parametrize("command", _commands())
def test_help_shows_every_unit_and_every_choice_literally(command, capsys):
    text = _help([command], capsys)
    click_command = typer.main.get_command(cli.app).commands[command]
    for parameter in click_command.params:
        help_text = " ".join((getattr(parameter, "help", None) or "").split())
        for unit in re.findall(r"\[[^\]]+\]", help_text):
            assert unit in text, (command, parameter.name, unit)
    for choice in CHOICES.get(command, ()):
        assert choice in text, (command, choice)
    assert "brief" not in text.lower() and "http" not in text.lower()


def test_run_help_names_the_duration_unit(capsys):
    assert "simulated time [s] (default 14)" in _help(["run"], capsys)


def test_version(capsys):
    assert _status(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"offroad-mpc {__version__}"


def test_progress_shows_rate_and_eta():
    screen = Console(width=120, file=io.StringIO(), record=True, color_system=None, force_terminal=True)
    with progress_bar(screen, "sweep", "runs") as progress:
        task = progress.add_task("sweep", total=10)
        for done in range(1, 6):
            time.sleep(0.02)
            progress.update(task, completed=done)
        progress.refresh()
        line = screen.export_text()
    assert "5/10" in line and "runs/s" in line and "ETA" in line


def test_progress_off_a_terminal_is_written_as_lines(monkeypatch):
    # in a log file or CI rich draws nothing until the end: a plain line now and then instead
    monkeypatch.setattr(console_module, "LOG_INTERVAL_S", 0.05)
    log = io.StringIO()
    screen = Console(file=log, force_terminal=False, width=120)
    with progress_bar(screen, "sweep", "runs") as progress:
        task = progress.add_task("sweep", total=10)
        for done in range(1, 11):
            time.sleep(0.03)
            if done % 2:
                progress.update(task, completed=done)
            else:
                progress.advance(task)
    lines = [line for line in log.getvalue().splitlines() if line.startswith("sweep: ")]
    assert len(lines) >= 2
    done, total = re.match(r"sweep: (\d+) of (\d+) runs, [0-9.]+ runs/s, ETA \d+ s$", lines[-1]).groups()
    assert int(total) == 10 and 1 <= int(done) <= 10


def test_progress_quiet_off_a_terminal_writes_nothing(monkeypatch):
    monkeypatch.setattr(console_module, "LOG_INTERVAL_S", 0.0)
    log = io.StringIO()
    with progress_bar(Console(file=log, force_terminal=False), "sweep", "runs", quiet=True) as progress:
        task = progress.add_task("sweep", total=3)
        for _ in range(3):
            progress.advance(task)
    assert log.getvalue().strip() == ""
