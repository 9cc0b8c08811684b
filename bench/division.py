#!/usr/bin/env python3
"""Internal division on a sparse scene: a thin spherical shell under central gravity.

The paper's plate-tectonics thought experiment: spheres in a shell a few diameters thick
around a rigid core (a Sphere wall), pulled to the centre by central gravity. The shell
is sparse in its bounding box, the case where cells laid over the box would cost far more
than the particles. The run is timed over --steps steps on one core.

    bench/division.py --n 1000000 --regions 64

Prints a table and, as its last line, one JSON object: n, regions, steps, seconds,
cundall_number, peak_rss_bytes, bytes_per_particle, attribute_bytes (particle attributes
+ chain heads + card pool) and the ratio peak_rss / attribute_bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parent
CACHE = HERE / "results"

R_CORE = 1.0          # core radius [m]
G_SURFACE = 9.81      # gravity at the core's surface [m/s^2]
LAYERS = 6            # shell thickness in particle radii
FRACTION = 0.25       # packing fraction of the random start


def shell_radius(n: int) -> float:
    """Particle radius [m] for n spheres at FRACTION in a shell LAYERS radii thick."""
    # n (4/3 pi r^3) = FRACTION * 4 pi R^2 (LAYERS r)  (thin shell, R = R_CORE + LAYERS r/2)
    r = 0.01
    for _ in range(50):
        rm = R_CORE + 0.5 * LAYERS * r
        r = (FRACTION * 3.0 * rm ** 2 * LAYERS / n) ** 0.5
    return r


def cached_shell(n: int, seed: int = 0) -> Path:
    """Generate (once, in a child process so its memory does not count) and cache the
    random shell packing; returns the .npz path."""
    CACHE.mkdir(exist_ok=True)
    path = CACHE / f"shell_{n}_{seed}.npz"
    if not path.exists():
        code = (
            "import sys, numpy as np, hidem.packing as P\n"
            f"n, r, s = {n}, {shell_radius(n)!r}, {seed}\n"
            f"pos, rad = P.random_shell(n, r, (0, 0, 0), {R_CORE!r}, {R_CORE!r} + {LAYERS} * r, rng=s)\n"
            f"np.savez(r'{path}', pos=pos, rad=rad)\n")
        subprocess.run([sys.executable, "-P", "-c", code], check=True)
    return path


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="number of spheres")
    ap.add_argument("--regions", type=int, default=1, help="sub-regions (1, 8, 27, 64, ...)")
    ap.add_argument("--steps", type=int, default=200, help="timed steps")
    ap.add_argument("--warmup", type=int, default=20, help="untimed steps first")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sort-every", type=int, default=None,
                    help="steps between spatial sorts (default: the simulation's, 1000); "
                         "a value below the step count puts a sort of the cards, the "
                         "largest transient of a run, inside the measurement")
    args = ap.parse_args(argv)

    import numpy as np
    import hidem

    data = np.load(cached_shell(args.n, args.seed))
    pos, rad = data["pos"], data["rad"]
    extra = {} if args.sort_every is None else {"sort_every": args.sort_every}
    sim = hidem.Simulation(law="hertz", dt="auto", regions=args.regions, **extra)
    sim.add_material(hidem.Material(young=1e7, poisson=0.25, density=2500.0,
                                    restitution=0.5, friction=0.5))
    sim.add_wall(hidem.Sphere((0, 0, 0), R_CORE, inside=False))
    sim.set_central_gravity((0, 0, 0), mu=G_SURFACE * R_CORE ** 2)
    sim.add_particles(pos, rad)
    del pos, rad, data
    sim.run(steps=args.warmup, progress=False)
    t0 = time.perf_counter()
    out = sim.run(steps=args.steps, progress=False)
    seconds = time.perf_counter() - t0
    mem = sim.memory()
    c = sim.counts()
    attribute = mem["particles"] + mem["chain_heads"] + mem["card_pool"]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    res = {
        "scene": "thin spherical shell under central gravity",
        "n": args.n, "regions": int(np.prod(sim.regions)), "steps": args.steps,
        "seconds": seconds, "cundall_number": args.n * args.steps / seconds,
        "peak_rss_bytes": peak, "bytes_per_particle": peak / args.n,
        "attribute_bytes": attribute, "peak_over_attributes": peak / attribute,
        "cards_per_particle": c["cards"] / args.n,
        "contacts_per_particle": (2 * c["pair_contacts"] + c["wall_contacts"]) / args.n,
        "transient_cells_peak_bytes": mem["cells_peak"], "division_bytes": mem["division"],
        "message_bytes": mem["message"],
        "dt": sim.dt, "energy_closure": out["energy_closure"],
        "sort_every": sim.sort_every, "rebuilds": c["rebuilds"],
    }
    print(f"{'n':>10} {'regions':>8} {'steps':>6} {'Cundall':>10} {'peak RSS MiB':>13} "
          f"{'attr MiB':>9} {'peak/attr':>9}")
    print(f"{res['n']:>10} {res['regions']:>8} {res['steps']:>6} {res['cundall_number']:>10.3g} "
          f"{peak / 2**20:>13.1f} {attribute / 2**20:>9.1f} {res['peak_over_attributes']:>9.3f}")
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
