"""A/B of the two pair contact kernels in one build: the batched, vectorised law
(hidem_contact_batch.f90, the default) against the scalar one (hidem_contact.f90).

Both run the same settled dense box (``hidem.scenes.dense_box(n)``, Hertz-Mindlin with
friction, walls, gravity) side by side in one process, timed in alternation (kernel A,
kernel B, A, B, ...) so that a slow spell of the machine hits both; the figure is the
Cundall number per CPU second (particles x steps / CPU s) of each timed run, the best
and the median printed. At the end the two trajectories are compared: they must agree to
round-off (tests/test_contact_batch.py holds them to it).

    .venv/bin/python bench/kernels.py --n 20000 --steps 300 --repeats 3

Last line: one JSON object with each kernel's figures and the ratio batched / scalar.
"""

from __future__ import annotations

import argparse
import resource
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402  (pins the thread pools to one core first)

import numpy as np  # noqa: E402

import hidem  # noqa: E402
from hidem import scenes  # noqa: E402


def _cpu() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_utime


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20000, help="spheres in the dense box")
    p.add_argument("--steps", type=int, default=300, help="steps per timed run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per kernel")
    p.add_argument("--dt", type=float, default=3.94e-6, help="time step [s] (the peers' "
                   "benchmark step; dense_box's own is smaller)")
    p.add_argument("--cache-dir", default=None, help="settled packings (default "
                   "bench/results/)")
    a = p.parse_args(argv)
    if a.cache_dir is None:
        a.cache_dir = str(_common.repo_root() / "bench" / "results")
    for name in ("n", "steps", "repeats"):
        if getattr(a, name) < 1:
            p.error(f"--{name} {getattr(a, name)} must be >= 1")
    if not a.dt > 0:
        p.error(f"--dt {a.dt} must be > 0 [s]")

    sims = {}
    for k in ("scalar", "batched"):
        s = scenes.dense_box(a.n, cache_dir=a.cache_dir)
        s.dt = a.dt
        s.kernel = k
        s.run(steps=50, progress=False)        # warm up: caches, first rebuild
        sims[k] = s
    res = {k: [] for k in sims}
    for _ in range(a.repeats):
        for k, s in sims.items():
            t0 = _cpu()
            s.run(steps=a.steps, progress=False)
            res[k].append(a.n * a.steps / (_cpu() - t0))
    rows = [[k, f"{max(v):.4g}", f"{_common.median(v):.4g}", " ".join(f"{x:.3g}" for x in v)]
            for k, v in res.items()]
    _common.print_table(rows, ["kernel", "best", "median", "each (CPU-time Cundall)"])
    r = sims["scalar"].radii.min()
    dx = float(np.abs(sims["scalar"].positions - sims["batched"].positions).max())
    ratio = _common.median(res["batched"]) / _common.median(res["scalar"])
    print(f"batched / scalar: x{ratio:.3f} (medians); trajectories {dx:.3g} m apart "
          f"({dx / r:.3g} of the smallest radius) after {50 + a.steps * a.repeats} steps")
    _common.print_json_last({
        "n": a.n, "steps": a.steps, "repeats": a.repeats, "dt": a.dt,
        "cundall_number_cpu": {k: max(v) for k, v in res.items()},
        "cundall_number_cpu_median": {k: _common.median(v) for k, v in res.items()},
        "cundall_numbers_cpu": res, "ratio_batched_over_scalar": ratio,
        "max_position_difference_m": dx, "machine": _common.machine_info()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
