"""The progress bar of every job that runs shots: shots done of the total, the rate, the time left, and
the last shot's outcome (rich, on stderr; off with --no-progress or --json)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text


class _Rate(ProgressColumn):
    """Shots per minute, over the run so far."""

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("-/min" if not speed else f"{60 * speed:.0f}/min")


@contextmanager
def shot_progress(label: str, totals: dict[str, int] | int, enabled: bool = True,
                  transient: bool = False) -> Iterator[Callable[..., None]]:
    """A bar per name in `totals` (or one, `label`, for an int); yields tick(shot, name=None), which
    advances that bar by one finished shot and shows its outcome."""
    if isinstance(totals, int):
        totals = {label: totals}
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), _Rate(),
                   TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                   TextColumn("{task.fields[last]}"), disable=not enabled, transient=transient)
    tasks = {name: bar.add_task(name, total=n, last="") for name, n in totals.items()}
    first = next(iter(tasks))

    def tick(shot, name: str | None = None) -> None:
        o = shot.outcome
        bar.update(tasks[name or first], advance=1,
                   last=f"shot {shot.index} ({o.target}): {o.outcome.replace('_', ' ')}")

    with bar:
        yield tick
