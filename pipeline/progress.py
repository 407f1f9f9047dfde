"""A progress bar with rate and ETA (rich, already a dependency of typer), on stderr.

Disabled automatically when stderr is not a terminal unless ``PIPELINE_PROGRESS=1``;
then it prints a plain line every ~10 % instead, so logs (CI, dvc) stay readable.
"""

from __future__ import annotations

import os
import sys
import time
from types import TracebackType


class Progress:
    """``with Progress(total, "babble", unit="samples") as bar: bar.advance(k)``;
    ``bar.postfix = "feasible 6.8%"`` adds text after the rate."""

    def __init__(self, total: int, description: str, unit: str = "it", enabled: bool = True):
        self.total, self.description, self.unit = total, description, unit
        self.enabled = enabled
        self.done = 0
        self.postfix = ""
        self.start = time.perf_counter()
        self._next_line = 0.1
        self._rich = None
        interactive = sys.stderr.isatty() or os.environ.get("PIPELINE_PROGRESS") == "1"
        if enabled and interactive and os.environ.get("PIPELINE_PROGRESS") != "0":
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._rich = RichProgress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(),
                TextColumn("eta"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[postfix]}"),
                console=Console(stderr=True),
                transient=False,
            )
            self._task = self._rich.add_task(description, total=total, rate="", postfix="")

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def rate(self) -> float:
        return self.done / max(self.elapsed, 1e-9)

    def advance(self, n: int) -> None:
        self.done += n
        rate = f"{_si(self.rate())} {self.unit}/s"
        if self._rich is not None:
            self._rich.update(self._task, advance=n, rate=rate, postfix=self.postfix)
        elif self.enabled and self.total and self.done / self.total >= self._next_line:
            self._next_line = (int(10 * self.done / self.total) + 1) / 10
            print(
                f"{self.description}: {self.done}/{self.total} {self.unit} "
                f"({100 * self.done / self.total:.0f}%), {rate}, {self.elapsed:.0f}s {self.postfix}",
                file=sys.stderr,
                flush=True,
            )

    def __enter__(self) -> Progress:
        if self._rich is not None:
            self._rich.start()
        return self

    def __exit__(self, et: type | None, e: BaseException | None, tb: TracebackType | None) -> None:
        if self._rich is not None:
            self._rich.stop()


def _si(v: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if v >= scale:
            return f"{v / scale:.2f}{unit}"
    return f"{v:.1f}"
