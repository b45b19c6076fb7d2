"""The terminal (rich): the run summary, compact for an 80-column terminal or wide, and progress
bars with rate and ETA.

Every text goes in as a :class:`rich.text.Text`, never as markup, so that units in brackets
(``[s]``, ``[m/s]``) are shown as they are written.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from rich import box
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from offroad_mpc.report.outputs import COMPACT_COLUMNS, SUMMARY_COLUMNS, summary_rows


def _header(label: str, compact: bool) -> Text:
    """A column label; in the compact table the unit goes on a second line (``t cross\\n[s]``)."""
    if compact and label.endswith("]") and " [" in label:
        name, unit = label.rsplit(" [", 1)
        return Text(f"{name}\n[{unit}")
    return Text(label)


def summary_table(runs: Sequence[dict[str, Any]], title: str, wide: bool = False) -> Table:
    """The summary of a run as a table: :data:`COMPACT_COLUMNS` (fits 80 columns) or, ``wide``,
    :data:`SUMMARY_COLUMNS`."""
    columns = SUMMARY_COLUMNS if wide else COMPACT_COLUMNS
    compact = not wide
    table = Table(title=Text(title), box=None if compact else box.HEAVY_HEAD, show_edge=not compact,
                  pad_edge=not compact, padding=(0, 1), title_justify="left", header_style="bold")
    for key, label in columns:
        justify = "left" if key in ("scheme", "manipulated_variable") else "right"
        table.add_column(_header(label, compact), justify=justify, no_wrap=True)
    for row in summary_rows(runs, columns):
        table.add_row(*(Text(cell) for cell in row))
    return table


class RateColumn(ProgressColumn):
    """How fast the work goes, e.g. ``1.25 runs/s`` (blank until rich has measured it)."""

    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("" if speed is None else f"{speed:.3g} {self.unit}/s")


LOG_INTERVAL_S = 15.0
"""Off a terminal (a log file, CI), the progress is written as a line at most this often [s]."""


class LoggedProgress(Progress):
    """A :class:`rich.progress.Progress` that, off a terminal (where rich draws nothing until the
    end), writes one plain line at most every :data:`LOG_INTERVAL_S`: done of total, rate, ETA."""

    def __init__(self, *columns: Any, label: str, unit: str, **kwargs: Any) -> None:
        super().__init__(*columns, **kwargs)
        self._label, self._unit = label, unit
        self._logged_at: float | None = None

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        super().update(task_id, **kwargs)
        self._log(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._log(task_id)

    def _log(self, task_id: TaskID) -> None:
        if self.disable or self.console.is_terminal:
            return
        now = self.get_time()
        if self._logged_at is None:
            self._logged_at = now
            return
        if now - self._logged_at < LOG_INTERVAL_S:
            return
        self._logged_at = now
        task = self._tasks[task_id]
        total = "?" if task.total is None else f"{task.total:g}"
        speed = task.speed
        rate = "" if not speed else f", {speed:.3g} {self._unit}/s"
        eta = "" if task.time_remaining is None else f", ETA {task.time_remaining:.0f} s"
        self.console.print(Text(f"{self._label}: {task.completed:g} of {total} {self._unit}{rate}{eta}"))


def progress_bar(console: Console, label: str, unit: str, quiet: bool = False) -> Progress:
    """A progress bar with count, rate, elapsed time and ETA (``ETA -:--:--`` until measured); off a
    terminal a line every :data:`LOG_INTERVAL_S` instead (:class:`LoggedProgress`)."""
    return LoggedProgress(
        TextColumn(label, markup=False), BarColumn(), MofNCompleteColumn(), RateColumn(unit),
        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
        console=console, disable=quiet, transient=True, label=label, unit=unit,
    )


def reporter(progress: Progress, task: TaskID) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``task`` of ``progress``."""
    return lambda done, total: progress.update(task, completed=done, total=total)


__all__ = ["LoggedProgress", "RateColumn", "progress_bar", "reporter", "summary_table"]
