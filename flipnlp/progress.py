"""One progress bar for long loops (rich): iteration, loss and an optional error [m]."""

from __future__ import annotations

from contextlib import contextmanager

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

UPDATE_EVERY = 50


class _Bar:
    def __init__(self, progress: Progress | None, task, total: int):
        self._progress, self._task, self._total = progress, task, total

    def update(self, done: int, loss: float, miss_m=float("nan")) -> None:
        """``miss_m`` [m] may be a callable, evaluated only when the bar is redrawn."""
        if self._progress is not None and (done % UPDATE_EVERY == 0 or done == self._total):
            miss = miss_m() if callable(miss_m) else miss_m
            self._progress.update(self._task, completed=done, loss=loss, miss=miss)


@contextmanager
def steps_progress(label: str, total: int, enabled: bool = True, show_miss: bool = False, metric: str = "loss"):
    """Context manager yielding a bar with ``update(done, loss, miss_m)``; a no-op when disabled.

    ``metric`` names the second number shown (the loss, or e.g. a count of landings).
    """
    if not enabled:
        yield _Bar(None, None, total)
        return
    text = metric + " {task.fields[loss]:.5g}" + ("  terminal miss {task.fields[miss]:.3g} m" if show_miss else "")
    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn(text), TimeRemainingColumn())
    with Progress(*columns) as progress:
        task = progress.add_task(label, total=total, loss=float("nan"), miss=float("nan"))
        yield _Bar(progress, task, total)
