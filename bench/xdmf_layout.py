#!/usr/bin/env python
"""File size and write time of a demo-like trajectory (HDF5 + XDMF) in the layout of the
installed hidem, and what one real dataset per frame (a copy of each frame, the other
layout every XDMF reader reads) would add.

    .venv/bin/python bench/xdmf_layout.py [--n 3000] [--frames 129] [--repeat 3]

The trajectory is that of ``make demo``: n balls in the lottery drum's hexagonal drum
(8 polygon walls), position, velocity and angular velocity at each frame, the XDMF files
written at the powers of two and at close as ``Simulation.output`` does. Prints the
median of ``--repeat`` runs of each variant, alternating.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

import hidem
from hidem.io import TrajectoryWriter
from hidem.io.frames import simulation_frame


def demo_like(n: int):
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -9.81))
    m = sim.add_material(hidem.Material(young=5e7, density=2500.0))
    sim.add_walls(hidem.walls.hexagonal_drum((0.0, 0.0, 0.0), (1, 0, 0), 0.3, 0.2))
    pos, r = hidem.packing.lattice(n, 0.008, origin=(-0.065, -0.16, -0.16),
                                   spacing=0.017, shape=(8, 19, 20))
    sim.add_particles(pos, r, material=m)
    return sim


def frames(sim, count: int, rng):
    base = simulation_frame(sim, fields=("position", "velocity", "angular_velocity"),
                            energies=True, walls=True)
    for k in range(count):
        fr = dict(base)
        fr["step"], fr["time"] = 1000 * k, 0.05 * k
        for f in ("position", "velocity", "angular_velocity"):
            fr[f] = base[f] + rng.normal(0.0, 1e-3, base[f].shape)
        yield fr


def write(path: Path, sim, count: int, copies: bool) -> float:
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    w = TrajectoryWriter(path, sim, fields=("position", "velocity", "angular_velocity"))
    for fr in frames(sim, count, rng):
        w.write(fr)
        if copies:                      # the alternative: a real dataset per frame
            k = w.frames - 1
            for f in ("position", "velocity", "angular_velocity"):
                w._f.create_dataset(f"copies/{f}/{k}", data=fr[f])
            w._f.flush()
    w.close()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--frames", type=int, default=129)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    sim = demo_like(a.n)
    times = {False: [], True: []}
    sizes = {}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.repeat):
            for copies in (False, True):
                p = Path(d) / f"t{int(copies)}.h5"
                times[copies].append(write(p, sim, a.frames, copies))
                sizes[copies] = sum(q.stat().st_size for q in Path(d).glob(f"t{int(copies)}*"))
        with h5py.File(Path(d) / "t0.h5", "r") as f:
            views = "xdmf" in f
    data = 3 * a.frames * a.n * 3 * 8
    print(f"hidem {hidem.__version__}: n = {a.n}, {a.frames} frames, 3 fields "
          f"({data / 1e6:.1f} MB of float64); per-frame views: {views}")
    for copies, label in ((False, "installed layout"), (True, "+ a copy per frame")):
        print(f"  {label:<20} {sizes[copies] / 1e6:8.2f} MB (HDF5 + XDMF)  "
              f"write {statistics.median(times[copies]):6.3f} s (median of {a.repeat})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
