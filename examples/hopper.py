#!/usr/bin/env python
"""A wedge hopper discharging through a slot: the flow rate against time.

    .venv/bin/python examples/hopper.py [--n 2000] [--out out/hopper] [--png]

Spheres (r = 1.5 mm) are poured into a wedge-shaped hopper (two inclined polygons, two
end walls) with a slot of width --slot at the bottom, closed by a gate (a plane) at
first. Once they have settled the gate is taken away from an observer (steering: the
wall is moved out of reach at speed) and the discharge is counted: the number of
spheres below the slot against time, which for a steady flow rises linearly (Beverloo).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import hidem


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="number of spheres")
    ap.add_argument("--slot", type=float, default=0.012, help="slot width [m]")
    ap.add_argument("--out", default="out/hopper", help="output folder")
    ap.add_argument("--png", action="store_true", help="write PNG frames")
    a = ap.parse_args(argv)
    if a.n < 1:
        ap.error(f"--n {a.n} must be >= 1")
    r = 1.5e-3
    if not (4 * r <= a.slot <= 0.05):
        ap.error(f"--slot {a.slot} m must be in [{4 * r}, 0.05] m")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
    grain = sim.add_material(hidem.SAND)
    half_w, depth, top, z0 = 0.06, 0.03, 0.16, 0.04       # hopper half width, depth [m]
    s = a.slot / 2
    walls = [
        # the two inclined sides (60 degrees), from the slot edges up to the top
        hidem.Polygon([(-s, 0, z0), (-s, depth, z0), (-half_w, depth, top), (-half_w, 0, top)]),
        hidem.Polygon([(s, 0, z0), (half_w, 0, top), (half_w, depth, top), (s, depth, z0)]),
        # the end walls (front and back)
        hidem.Plane((0, 0, 0), (0, 1, 0)),
        hidem.Plane((0, depth, 0), (0, -1, 0)),
        # the gate under the slot, and the floor far below
        hidem.Plane((0, 0, z0), (0, 0, 1)),
        hidem.Plane((0, 0, -0.05), (0, 0, 1)),
    ]
    sim.add_walls(walls)
    gate = 4
    # pour: a loose random block (solid fraction 0.25) above the wedge, clear of its
    # sides: the wedge is wider than the block from z = z_pour up
    bx = half_w - 0.02
    z_pour = z0 + (bx + r - s) * (top - z0) / (half_w - s) + r
    h = a.n * 4.0 / 3.0 * np.pi * r ** 3 / (0.25 * 2 * bx * depth)
    pos, rad = hidem.packing.random_box(a.n, r, (-bx, 0.0, z_pour), (bx, depth, z_pour + h),
                                        rng=0)
    sim.add_particles(pos, rad, material=grain)
    print(f"hopper: {sim.n} spheres, slot {a.slot * 1000:.0f} mm, dt = {sim.dt * 1e6:.1f} us")
    sim.output(out / "hopper.h5", interval=0.02, fields=("position",))

    res = sim.run(duration=0.5, progress=False)        # fill and settle on the gate
    print(f"  filled: {res['steps']} steps, Cundall number {res['cundall_number']:.3g}")
    sim.set_wall_motion(gate, velocity=(0.0, 0.0, -5.0))   # the gate drops away

    t_open = sim.time
    rows = []

    def count(s_):
        below = int(np.sum(s_.positions[:, 2] < z0 - r))
        rows.append((s_.time - t_open, below))
        if s_.wall_state(gate)["point"][2] < -0.055:        # parked below the floor
            s_.set_wall_motion(gate, velocity=(0.0, 0.0, 0.0))

    sim.attach(count, interval=0.01)
    res = sim.run(duration=0.5, progress=False)
    rows = np.array(rows)
    flowing = rows[(rows[:, 1] > 0.1 * a.n) & (rows[:, 1] < 0.7 * a.n)]
    print("  t after opening [s]   discharged")
    for t, k in rows[::5]:
        print(f"  {t:8.2f}             {int(k):6d}")
    if len(flowing) > 2:
        rate = np.polyfit(flowing[:, 0], flowing[:, 1], 1)[0]
        print(f"  steady discharge rate: {rate:.0f} spheres/s")
    e = sim.energies()
    print(f"  Cundall number {res['cundall_number']:.3g}; energy closure "
          f"{e['closure_error']:.3g} J of {e['reference'] + e['boundary_work']:.3g} J")
    if a.png:
        from hidem.io.render import render_frame  # noqa: PLC0415
        render_frame(sim, out / "hopper_end.png", view="front", color_by="speed")
    sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
