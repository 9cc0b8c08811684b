#!/usr/bin/env python
"""Driven regions, sinks and sources (issue 20): the properties the issue asks for, and
what they cost.

    .venv/bin/python bench/sources.py             # everything (a few minutes)
    .venv/bin/python bench/sources.py --quick     # small scenes, no Cundall numbers

Measured (each on its own small scene, see the functions below):

* driven_velocity_max_err: max |v - field| over the driven particles, sampled every
  ms of a pile through which a layer is driven down [m/s] (the field is imposed: 0.0);
* mass_rate_rel_err: |inserted - rate t| / (rate t) over >= 1000 insertions;
* mass_rate_rel_err_size_laws, insertions_size_laws_min: the same, the largest over
  the size laws uniform in volume, lognormal, discrete by mass and by number (each
  >= 1000 insertions, the fewest printed);
* max_insertion_overlap: the largest overlap [m] of any two spheres or a sphere and a
  wall among 600 spheres inserted at rest without gravity (0.0: none, ever);
* restart_mid_insertion_bit_identical: a run checkpointed while a source inserts and
  restarted equals the straight run, bit for bit;
* recycled_mass_rel_err: max over time of |mass in the box + mass owed to the source -
  initial mass| / initial mass with a sink recycling into a source;
* energy_closure: the ledger's closure error / the energy that flowed, the largest of a
  driven pile and a fed and drained box;
* cundall_shell_regions: particles x steps / s of the settled 10^5 shell of
  ``examples/shell.py --long`` (from the packing cache) on its rigid core under central
  gravity, its ridge and trench driven and its sink recycling into its source (one
  thread, no division, wall clock);
* cundall_no_regions: bench/cundall.py --n 100000 with this build (a scene without
  regions; compare with the main branch's build on the same machine, docs/performance.md).

The last line is one JSON object with these keys.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE))
import _common  # noqa: E402,F401  (first: one thread before numpy/hidem load)

import numpy as np  # noqa: E402

import hidem  # noqa: E402
import hidem.checkpoint as hc  # noqa: E402
from hidem import sources  # noqa: E402

SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=20.0)
LO, HI = np.zeros(3), np.array([0.1, 0.1, 0.2])
TOP = sources.Box((0.005, 0.005, 0.15), (0.095, 0.095, 0.195))
BOTTOM = sources.Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.02))
R0, R1 = 1.0e-3, 1.5e-3


def box(gravity=(0, 0, -9.81)):
    sim = hidem.Simulation(law="linear", dt="auto", skin=5e-4, gravity=gravity)
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    return sim


def flow(e, pe0):
    return abs(e["driven_work"]) + abs(e["exchange_work"]) + e["damping"] \
        + abs(e["friction"]) + abs(e["potential"] - pe0) + abs(e["boundary_work"])


def _pile():
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(hidem.GLASS)
    lo, hi = np.zeros(3), np.array([0.03, 0.03, 0.06])
    sim.add_walls(hidem.box(lo, hi))
    pos, r = hidem.packing.random_box(300, 1.5e-3, lo, hi * [1, 1, 0.6], rng=1)
    sim.add_particles(pos, r)
    return sim


def driven(quick):
    """A glass pile in a box: (a) a layer in the middle driven down at 0.3 m/s (beads
    fall in and leave below), the velocity error sampled every ms; (b) a layer at the
    bottom lifting at 0.5 m/s for 20 ms, the ledger's closure. (Two layers squeezing the
    beads between them, 0.8 m/s closing, crush them: elastic energies of a joule, where
    the integration error, not the booking, takes the closure to a few %.)"""
    sim = _pile()
    mid = sim.add_driven_region(sources.Box((0, 0, 0.012), (0.03, 0.03, 0.024)),
                                velocity=(0, 0, -0.3))
    err = 0.0
    for _ in range(10 if quick else 20):
        sim.run(duration=1e-3, progress=False)
        d = sim.driven
        err = max(err, float(np.abs(sim.velocities[d] - [0, 0, -0.3]).max(initial=0.0)))
    sim = _pile()
    sim.add_driven_region(sources.Box((0, 0, 0), (0.03, 0.03, 0.008)), velocity=(0, 0, 0.5))
    sim.run(steps=1, progress=False)
    pe0 = sim.energies()["potential"]
    sim.run(duration=0.02, progress=False)
    e = sim.energies()
    return err, abs(e["closure_error"]) / flow(e, pe0)


def mass_rate():
    sim = box()
    pos, r = hidem.packing.random_box(50, R1, LO, HI * [1, 1, 0.1], rng=0)
    sim.add_particles(pos, r)
    rate, stop = 0.5, 0.05
    src = sim.add_source(TOP, rate=rate, radius=R0, radius_max=R1, velocity=(0, 0, -0.5),
                         seed=3, stop=stop)
    sim.run(duration=0.06, progress=False)
    rep = src.report()
    return abs(rep["inserted_mass"] - rate * stop) / (rate * stop), rep["inserted"]


SIZE_LAWS = {"volume": ("volume", R0, R1),
             "lognormal": ("lognormal", 1.2e-3, 0.12, R0, R1),
             "discrete_mass": ("discrete", [R0, 1.25e-3, R1], [0.2, 0.3, 0.5]),
             "discrete_number": ("discrete", [R0, 1.25e-3, R1], [0.2, 0.3, 0.5], "number")}


def mass_rate_sizes():
    """mass_rate's measure for each size law (no gravity, 0.6 kg/s over 0.05 s, run to
    0.06 s): {law: (relative error, insertions)}."""
    out = {}
    for name, law in SIZE_LAWS.items():
        sim = box(gravity=(0, 0, 0))
        pos, r = hidem.packing.random_box(50, R1, LO, HI * [1, 1, 0.1], rng=0)
        sim.add_particles(pos, r)
        rate, stop = 0.6, 0.05
        src = sim.add_source(TOP, rate=rate, radius=law, seed=3, stop=stop)
        sim.run(duration=0.06, progress=False)
        rep = src.report()
        out[name] = (abs(rep["inserted_mass"] - rate * stop) / (rate * stop), rep["inserted"])
    return out


def insertion_overlap():
    sim = box(gravity=(0, 0, 0))
    pos, r = hidem.packing.random_box(100, R1, TOP.lo, TOP.hi, rng=1)
    sim.add_particles(pos, r)
    sim.add_source(TOP, count=600, radius=R0, radius_max=R1, seed=5, stop=0.02)
    sim.run(duration=0.03, progress=False)
    x, rr = sim.positions, sim.radii
    d = np.linalg.norm(x[:, None] - x[None], axis=2) - (rr[:, None] + rr[None])
    np.fill_diagonal(d, np.inf)
    wall = np.minimum((x - rr[:, None] - LO).min(), (HI - x - rr[:, None]).min())
    return max(0.0, -float(d.min()), -float(wall))


def restart_mid_insertion():
    def make():
        sim = box()
        pos, r = hidem.packing.random_box(60, R1, LO, HI * [1, 1, 0.1], rng=0)
        sim.add_particles(pos, r)
        sim.add_source(TOP, rate=0.3, radius=R0, radius_max=R1, seed=11,
                       velocity=(0, 0, -0.5), stop=0.2)
        sim.add_sink(BOTTOM)
        return sim
    a = make()
    a.run(duration=0.02, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = hc.write(a, Path(tmp) / "mid.bin")
        a.run(duration=0.02, progress=False)
        b = hc.restart(path)
        b.run(duration=0.02, progress=False)
    same = a.n == b.n and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in
                              ("positions", "velocities", "angular_velocities", "ids"))
    return bool(same and a.energies() == b.energies())


def recycling():
    sim = box()
    pos, r = hidem.packing.random_box(300, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.6], rng=4)
    sim.add_particles(pos, r)
    m0 = sim.masses.sum()
    eps = 1e-12
    src = sim.add_source(TOP, rate=eps, radius=R0, radius_max=R1, seed=9,
                         velocity=(0, 0, -0.3))
    sim.add_sink(BOTTOM, recycle_to=src)
    err, e_max = 0.0, 0.0
    sim.run(steps=1, progress=False)
    pe0 = sim.energies()["potential"]
    for _ in range(10):
        sim.run(duration=0.02, progress=False)
        rs = src.report()
        owed = rs["target"] - rs["inserted_mass"]
        err = max(err, abs(sim.masses.sum() + owed - m0 - eps * sim.time) / m0)
    e = sim.energies()
    return err, abs(e["closure_error"]) / flow(e, pe0)


def shell_scene(n=100000, regions=1):
    """The settled shell of ``examples/shell.py --long`` (n spheres of 2-3 cm on a core of
    0.6 sqrt(n / 3000) m under central gravity, settled once and kept in the packing
    cache, bench/results/shell_settled_*.npz: the first run settles it, minutes), with
    its ridge and trench driven at 0.05 m/s and the recycling sink and source."""
    from hidem import scenes
    sim, info = scenes.shell(n=n, core_radius=0.6 * (n / 3000) ** 0.5, speed=0.05,
                             regions=regions, cache=True)
    return sim


def cundall_shell(n=100000, steps=100):
    sim = shell_scene(n)
    sim.run(steps=5, progress=False)
    r = sim.run(steps=steps, progress=False)
    return n * steps / r["seconds"]


def cundall_no_regions():
    out = subprocess.run([sys.executable, str(_HERE / "cundall.py"), "--n", "100000",
                          "--quiet"], capture_output=True, text=True, timeout=1800)
    return json.loads(out.stdout.strip().splitlines()[-1])["cundall_number"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="no Cundall numbers")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    res = {}
    res["driven_velocity_max_err"], e1 = driven(a.quick)
    res["mass_rate_rel_err"], res["insertions"] = mass_rate()
    sizes = mass_rate_sizes()
    res["mass_rate_rel_err_size_laws"] = max(v[0] for v in sizes.values())
    res["insertions_size_laws_min"] = min(v[1] for v in sizes.values())
    res["max_insertion_overlap"] = insertion_overlap()
    res["restart_mid_insertion_bit_identical"] = restart_mid_insertion()
    res["recycled_mass_rel_err"], e2 = recycling()
    res["energy_closure"] = max(e1, e2)
    if not a.quick:
        res["cundall_shell_regions"] = cundall_shell()
        res["cundall_no_regions"] = cundall_no_regions()
    res["seconds"] = time.perf_counter() - t0
    for k, v in res.items():
        print(f"{k:40s} {v}")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
