"""Progress bars for long loops (rich), silent when disabled."""

from __future__ import annotations

from contextlib import contextmanager

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

UPDATE_EVERY = 50


class _Bar:
    def __init__(self, progress: Progress | None, task):
        self._progress, self._task = progress, task

    def update(self, done: int, loss: float, position_error_m: float) -> None:
        if self._progress is not None and (done % UPDATE_EVERY == 0 or done == self._progress.tasks[0].total):
            self._progress.update(self._task, completed=done, loss=loss, err=position_error_m)


@contextmanager
def adam_progress(total: int, enabled: bool = True):
    """A bar showing Adam's iteration, loss and terminal position error [m]."""
    if not enabled:
        yield _Bar(None, None)
        return
    columns = (
        TextColumn("Adam"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.5g}  terminal miss {task.fields[err]:.3g} m"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=False) as progress:
        task = progress.add_task("adam", total=total, loss=float("nan"), err=float("nan"))
        yield _Bar(progress, task)
