"""One progress bar for every long job (rendering, training, evaluations).

A rich bar on a terminal; on a log or CI (no terminal) a plain line per 10 %; nothing when
disabled. ``total=None`` is an open-ended job (a spinner, and no plain lines).
"""

from __future__ import annotations

import sys
from types import TracebackType


class ProgressBar:
    def __init__(self, enabled: bool, what: str, total: int | None, transient: bool = False) -> None:
        self.p = None
        self.plain = enabled and not sys.stderr.isatty() and not sys.stdout.isatty()
        self.what, self.total, self.done, self.next = what, total, 0, 0.1
        if enabled and not self.plain:
            from rich.progress import (  # lazy: only a job with a bar on a terminal needs it
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            columns = [TextColumn("{task.description}"), BarColumn()]
            columns += [MofNCompleteColumn(), TimeRemainingColumn()] if total else [TimeElapsedColumn()]
            self.p = Progress(*columns, TextColumn("{task.fields[info]}"), transient=transient)
            self.p.start()
            self.task = self.p.add_task(what, total=total, info="")

    def advance(self, n: int = 1, info: str | None = None, description: str | None = None) -> None:
        self.done += n
        if self.plain and self.total and self.done / self.total >= self.next - 1e-9:
            print(f"{description or self.what}: {self.done}/{self.total} {info or ''}", flush=True)
            self.next += 0.1
        if self.p is not None:
            fields = {"info": info} if info is not None else {}
            if description is not None:
                fields["description"] = description
            self.p.update(self.task, advance=n, **fields)

    def update(self, completed: int, info: str | None = None, description: str | None = None) -> None:
        """Set the absolute count (for jobs that report progress as a total so far)."""
        self.advance(completed - self.done, info, description)

    def stop(self) -> None:
        if self.p is not None:
            self.p.stop()
            self.p = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()
