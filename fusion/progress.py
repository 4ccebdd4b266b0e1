"""Progress bars (rich) that stay quiet when output is not a terminal or when asked."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def progress_bar(description: str, total: int, *, enabled: bool | None = None) -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n=1)``. A bar is shown on a terminal (stderr) only."""
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show or total <= 1:
        def nothing(n: int = 1) -> None:
            return None

        yield nothing
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  transient=True) as p:
        task = p.add_task(description, total=total)
        def advance(n: int = 1) -> None:
            p.advance(task, n)

        yield advance
