"""Shared helpers of the hidem benchmarks (standard library + numpy only).

Import this module *before* hidem or numpy in a benchmark script: ``one_core()`` (called
on import) pins the thread pools to one core, so that the figures are per core.

    import _common                      # sets OMP_NUM_THREADS=1 & co. first
    import hidem
    ...
    _common.print_json_last({"n": n, ...})

Helpers: ``one_core``, ``peak_rss_bytes``, ``current_rss_bytes``, ``Timer``,
``median``, ``time_repeats``, ``print_table``, ``print_json_last``, ``machine_info``,
``repo_root``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Sequence

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def one_core(pin: bool = False) -> None:
    """Limit the run to one core: set OMP_NUM_THREADS (and the BLAS pools' variables) to
    1 unless already set, and warn if hidem or numpy were imported before (then the
    setting may come too late). ``pin=True`` also binds the process to one CPU
    (os.sched_setaffinity, Linux) -- the CPU it is running on now."""
    late = [m for m in ("hidem", "numpy") if m in sys.modules]
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    if late and os.environ.get("OMP_NUM_THREADS") != "1":
        print(f"warning: {', '.join(late)} imported before bench/_common.one_core(); "
              f"OMP_NUM_THREADS = {os.environ.get('OMP_NUM_THREADS')}", file=sys.stderr)
    if pin and hasattr(os, "sched_setaffinity"):
        try:
            cpus = sorted(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {cpus[0]})
        except OSError:
            pass


one_core()


def repo_root() -> Path:
    """The repository root (the parent of bench/)."""
    return Path(__file__).resolve().parents[1]


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far [bytes] (getrusage ru_maxrss: KiB
    on Linux, bytes on macOS)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) if sys.platform == "darwin" else int(r) * 1024


def current_rss_bytes() -> int:
    """Resident set size now [bytes] (from /proc/self/statm; falls back to the peak)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return peak_rss_bytes()


class Timer:
    """Wall-clock timer (time.perf_counter) as a context manager: ``.seconds`` [s].
    ``process=True`` measures this process's CPU time instead."""

    def __init__(self, process: bool = False):
        self._clock = time.process_time if process else time.perf_counter
        self.seconds = float("nan")

    def __enter__(self):
        self._t0 = self._clock()
        return self

    def __exit__(self, *exc):
        self.seconds = self._clock() - self._t0
        return False


def median(values: Iterable[float]) -> float:
    """Median of the values (nan for none)."""
    v = [float(x) for x in values]
    return statistics.median(v) if v else float("nan")


def time_repeats(fn: Callable[[], object], repeats: int = 3) -> list:
    """Call ``fn()`` ``repeats`` times; return the wall times [s] of each call."""
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"repeats = {repeats!r} must be an int >= 1")
    out = []
    for _ in range(repeats):
        with Timer() as t:
            fn()
        out.append(t.seconds)
    return out


def _fmt(x) -> str:
    if isinstance(x, float):
        if math.isnan(x) or math.isinf(x):
            return str(x)
        if x != 0 and (abs(x) >= 1e6 or abs(x) < 1e-3):
            return f"{x:.4g}"
        return f"{x:.4g}"
    return str(x)


def print_table(rows: Sequence[Sequence], header: Sequence[str] | None = None,
                file=None) -> None:
    """Print rows as a plain, aligned text table (to stdout by default)."""
    file = file or sys.stdout
    cells = [[_fmt(c) for c in r] for r in rows]
    if header is not None:
        cells.insert(0, [str(h) for h in header])
    if not cells:
        return
    widths = [max(len(r[k]) for r in cells if k < len(r)) for k in range(max(map(len, cells)))]
    for i, r in enumerate(cells):
        print("  ".join(c.rjust(w) if i else c.ljust(w) for c, w in zip(r, widths)),
              file=file)
        if i == 0 and header is not None:
            print("  ".join("-" * w for w in widths), file=file)
    file.flush()


def _jsonable(x):
    try:
        import numpy as np  # noqa: PLC0415
    except ImportError:  # pragma: no cover
        np = None
    if np is not None:
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.floating):
            return float(x)
        if isinstance(x, np.ndarray):
            return x.tolist()
    if isinstance(x, (tuple, set)):
        return list(x)
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x)}")


def print_json_last(obj: dict) -> None:
    """Print ``obj`` as one line of JSON on stdout and flush: the benchmark's last line,
    for machines to read (``json.loads(out.splitlines()[-1])``). Nothing may be printed
    after it."""
    sys.stdout.flush()
    sys.stderr.flush()
    print(json.dumps(obj, default=_jsonable, sort_keys=False), flush=True)


def machine_info() -> dict:
    """A few facts about the machine: python, platform, cpu model, logical cpus,
    OMP_NUM_THREADS."""
    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"python": platform.python_version(), "platform": platform.platform(),
            "cpu": model, "logical_cpus": os.cpu_count(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
