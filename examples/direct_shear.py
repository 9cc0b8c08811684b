#!/usr/bin/env python
"""A direct-shear test (as the photoelastic direct-shear experiments behind HiDEM's gouge
work): a split box, its lower half fixed, its upper half pushed along x at a set speed
while a servo holds the normal stress on a rough lid; polydisperse (+-20 %) frictional
spheres, smooth front and back faces; a transmitted-wave probe (a small velocity pulse
from the floor, its arrival at the lid) before the shear and at every frame.

    .venv/bin/python examples/direct_shear.py [--strain 0.5] [--frames 10]
                                              [--out out/direct_shear]

Writes out/direct_shear/: direct_shear.h5 + .xmf (the particles; the walls in
direct_shear_walls.xmf), direct_shear_contacts.h5 + .xmf (the contact network as lines,
normal force as cell data), frame_*.png (the force chains), stress_dilation.png
(against the displacement over the sample's thickness), force_distribution.png,
wave_probe.png, direct_shear.ckpt (+ .cell.json) and summary.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from hidem import scenes_gouge


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--length", type=int, default=20, help="box along x [mean diameters]")
    ap.add_argument("--width", type=int, default=6, help="box along z [mean diameters]")
    ap.add_argument("--height", type=int, default=12, help="sample [mean diameters]")
    ap.add_argument("--stress", type=float, default=1e4, help="normal stress [Pa]")
    ap.add_argument("--inertial-number", type=float, default=0.01)
    ap.add_argument("--strain", type=float, default=0.5,
                    help="displacement over the sample's thickness")
    ap.add_argument("--frames", type=int, default=10, help="frames written")
    ap.add_argument("--no-probes", action="store_true", help="no wave probes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/direct_shear", help="output folder")
    a = ap.parse_args(argv)
    w0 = time.perf_counter()
    cell = scenes_gouge.direct_shear(length=a.length, width=a.width, height=a.height,
                                     stress=a.stress, inertial_number=a.inertial_number,
                                     seed=a.seed)
    print(f"consolidated {cell.sim.n} spheres in {time.perf_counter() - w0:.1f} s: "
          f"{cell.consolidation} (dt = {cell.sim.dt:.3g} s)", file=sys.stderr)
    s = scenes_gouge.run_experiment(cell, a.out, strain=a.strain, frames=a.frames,
                                    probes=not a.no_probes, name="direct_shear",
                                    say=lambda m: print(m, file=sys.stderr, flush=True))
    s["seconds_total"] = time.perf_counter() - w0
    print(json.dumps(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
