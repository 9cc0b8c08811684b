#!/usr/bin/env python
"""HiDEM's thought experiment on plate motion (Sakaguchi & Nishiura 2009, Fig. 8): a
shell of frictional spheres on a rigid core under central gravity, a ridge driven
outwards over the north pole and a trench driven inwards on the equator, the material
the trench takes down recycled into the ridge; a line of tracers on the initial equator.

    .venv/bin/python examples/shell.py [--n 3000] [--time 20] [--out out/shell]
    .venv/bin/python examples/shell.py --long        # 10^5 spheres, internal division
    .venv/bin/python examples/shell.py --long --time 1.5 --frames 3   # what fits an hour

--long settles its shell once (about 1.5 s of simulated time, 15 min on a shared core)
and keeps it in the packing cache (bench/results/shell_settled_n100000_*.npz, or
$HIDEM_CACHE_DIR), which bench/sources.py's Cundall number of the shell reads too.

Writes out/shell/: shell.h5 + shell.xmf (frames of a varying particle count,
hidem.io.varying; ParaView: open shell.xmf), frame_*.png (seen from outside, tracers
red, the ridge's spheres blue, the trench's green), history.png (angular momentum of
the shell about the core and the trench's asymmetry against time), summary.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

import hidem
from hidem import scenes
from hidem.io.varying import FrameWriter, write_xdmf


def render(sim, info, path, view=(1.0, 0.6, 0.5)):
    """The hemisphere facing ``view``, orthographic, far spheres first."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    v = np.asarray(view, float) / np.linalg.norm(view)
    up = np.array([0.0, 0.0, 1.0]) - v[2] * v
    up /= np.linalg.norm(up)
    right = np.cross(up, v)
    x, r = sim.positions, sim.radii
    depth = x @ v
    front = depth > 0
    col = np.tile([0.75, 0.72, 0.65, 1.0], (sim.n, 1))
    ridge, trench = info["ridge"].region, info["trench"].region
    col[ridge.contains(x)] = [0.2, 0.35, 0.9, 1.0]
    col[trench.contains(x)] = [0.1, 0.65, 0.3, 1.0]
    col[np.isin(sim.ids, info["tracer_ids"])] = [0.9, 0.1, 0.1, 1.0]
    o = np.argsort(depth[front])
    px, py = (x[front] @ right)[o], (x[front] @ up)[o]
    fig = Figure(figsize=(6, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 0.94])
    R = info["outer_radius"] * 1.05
    ax.set_xlim(-R, R)
    ax.set_ylim(-R, R)
    ax.set_aspect("equal")
    ax.axis("off")
    s = (r[front][o] / R * 6 * 72 / 2) ** 2 * np.pi   # marker area [pt^2]
    ax.scatter(px, py, s=s, c=col[front][o], linewidths=0)
    fig.suptitle(f"t = {sim.time:.2f} s, {sim.n} spheres")
    fig.savefig(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000, help="spheres in the shell")
    ap.add_argument("--time", type=float, default=None,
                    help="simulated time [s] (default 10, with --long 60)")
    ap.add_argument("--frames", type=int, default=10, help="frames written")
    ap.add_argument("--speed", type=float, default=0.05, help="band speed [m/s]")
    ap.add_argument("--out", default="out/shell", help="output folder")
    ap.add_argument("--long", action="store_true",
                    help="10^5 spheres on 8 sub-regions, 60 s (hours on one core)")
    a = ap.parse_args(argv)
    n, regions, t_end = a.n, 1, 10.0 if a.time is None else a.time
    if a.long:
        n, regions, t_end = 100000, (2, 2, 2), 60.0 if a.time is None else a.time
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    w0 = time.perf_counter()
    core = 0.6 * (n / 3000) ** 0.5      # the same thickness in layers at any n
    # the long run's settled shell is kept in the packing cache (bench/results/)
    sim, info = scenes.shell(n=n, core_radius=core, speed=a.speed, regions=regions,
                             verbose=True, cache=a.long)
    w_settled = time.perf_counter()
    print(f"settled {n} spheres in {time.perf_counter() - w0:.1f} s (dt = {sim.dt:.3g} s)",
          file=sys.stderr)
    m0 = sim.masses.sum()
    tracers = info["tracer_ids"]
    writer = FrameWriter(out / "shell.h5", extra={
        "tracer": lambda s: np.isin(s.ids, tracers).astype(np.int8),
        "driven": lambda s: s.driven.astype(np.int8)})
    hist = {"time": [], "L": [], "asymmetry": [], "mass": []}
    t0 = sim.time

    def record(s):
        hist["time"].append(s.time - t0)
        hist["L"].append(scenes.shell_angular_momentum(s).tolist())
        hist["asymmetry"].append(scenes.shell_sink_asymmetry(s, info))
        rs = info["source"].report() if info["source"] else {"target": 0, "inserted_mass": 0}
        hist["mass"].append(float(s.masses.sum() + rs["target"] - rs["inserted_mass"]))

    record(sim)
    writer.write(sim)
    render(sim, info, out / "frame_000.png")
    obs = sim.attach(record, interval=t_end / 200)
    step0, w_run, run_s = sim.step, time.perf_counter(), 0.0
    for k in range(1, a.frames + 1):
        run_s += sim.run(duration=t_end / a.frames)["seconds"]
        writer.write(sim)
        render(sim, info, out / f"frame_{k:03d}.png")
    sim.detach(obs)
    write_xdmf(out / "shell.h5")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    t = np.array(hist["time"])
    L = np.array(hist["L"])
    fig = Figure(figsize=(7, 6), dpi=100)
    FigureCanvasAgg(fig)
    a1, a2 = fig.add_subplot(211), fig.add_subplot(212)
    for k, lab in enumerate("xyz"):
        a1.plot(t, L[:, k], label=f"L{lab}")
    a1.plot(t, np.linalg.norm(L, axis=1), "k", label="|L|")
    a1.set_ylabel("angular momentum [kg m^2/s]")
    a1.legend(fontsize=8)
    a2.plot(t, hist["asymmetry"])
    a2.set_ylabel("trench asymmetry (N - S) / (N + S)")
    a2.set_xlabel("time [s]")
    fig.savefig(out / "history.png")
    e = sim.energies()
    steps = sim.step - step0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024   # Linux: KiB
    summary = {"n": n, "seconds": time.perf_counter() - w0,
               "settle_seconds": w_settled - w0, "settle": info["settle"],
               "run_seconds": time.perf_counter() - w_run, "steps": steps,
               "cundall_number": n * steps / run_s if run_s > 0 else None,
               "peak_rss_bytes": peak, "bytes_per_particle": peak / n,
               "regions": regions, "time": sim.time - t0,
               "dt": sim.dt, "final_n": sim.n,
               "mass_rel_err": float(np.max(np.abs(np.array(hist["mass"]) - m0)) / m0),
               "L_final": L[-1].tolist(), "L_max": float(np.linalg.norm(L, axis=1).max()),
               "asymmetry_final": hist["asymmetry"][-1],
               "removed": info["sink"].report()["removed"] if info["sink"] else 0,
               "inserted": info["source"].report()["inserted"] if info["source"] else 0,
               "closure_error": e["closure_error"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
