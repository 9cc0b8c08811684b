"""The progress report of ``Simulation.run``: tqdm's bar on a terminal, plain lines
elsewhere (a log file or a pipe would otherwise get one long line of carriage returns).
"""

from __future__ import annotations

import sys
import time
from typing import Optional

#: seconds between two plain lines
PLAIN_INTERVAL = 10.0


class PlainProgress:
    """The part of tqdm's interface that ``run`` uses, printing one line per
    ``interval`` seconds [s] (default PLAIN_INTERVAL; none for a run shorter than
    ``delay`` [s]) to ``file`` (default stderr):
    steps done of the total, the postfix (simulated time, Cundall number), ETA [s]."""

    def __init__(self, total: int, file=None, interval: Optional[float] = None,
                 delay: float = 0.0):
        self.total, self.n = int(total), 0
        self.file = file if file is not None else sys.stderr
        self.interval = float(PLAIN_INTERVAL if interval is None else interval)
        self.delay = float(delay)
        self.t0 = time.perf_counter()
        self.last = self.t0 + max(self.delay - self.interval, 0.0)
        self.postfix = ""
        self.due = False

    def update(self, k: int) -> None:
        self.n += int(k)
        now = time.perf_counter()
        # the line waits for the postfix that ``run`` sets just after each update
        self.due = now - self.last >= self.interval and self.n < self.total

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self.postfix = text
        if getattr(self, "due", False):
            self.due = False
            self.last = time.perf_counter()
            self._line(self.last)

    def _line(self, now: float) -> None:
        el = now - self.t0
        eta = el * (self.total - self.n) / self.n if self.n else float("nan")
        print(f"hidem run: step {self.n}/{self.total} ({100.0 * self.n / self.total:.1f} %), "
              f"{self.postfix}, ETA {eta:.0f} s", file=self.file, flush=True)

    def close(self) -> None:
        pass


def progress_bar(total: int, progress):
    """tqdm's bar when stderr is a terminal, else PlainProgress; ``progress`` True shows
    it from the start, None only for runs longer than about two seconds."""
    delay = 0.0 if progress else 2.0
    if not getattr(sys.stderr, "isatty", lambda: False)():
        return PlainProgress(total, delay=delay)
    from tqdm.auto import tqdm  # noqa: PLC0415
    return tqdm(total=total, unit="step", delay=delay, leave=bool(progress),
                dynamic_ncols=True)
