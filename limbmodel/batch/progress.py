"""A progress bar over the trials of a batch: on a terminal only (stderr a tty), never in a log file."""

from __future__ import annotations

import sys
from typing import TextIO


class TrialProgress:
    """``[#####-----] 3/6 trials`` redrawn on stderr when it is a terminal; silent otherwise or when ``quiet``."""

    WIDTH = 30

    def __init__(self, total: int, stream: TextIO | None = None, quiet: bool = False):
        self.total, self.done = total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.active = not quiet and total > 0 and hasattr(self.stream, "isatty") and self.stream.isatty()

    def advance(self, label: str = "") -> None:
        """One more trial finished (``label``: its folder)."""
        self.done += 1
        if not self.active:
            return
        filled = self.WIDTH * self.done // self.total
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        self.stream.write(f"\r[{bar}] {self.done}/{self.total} trials {label[:30]:<30}")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()
