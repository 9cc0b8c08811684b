#!/usr/bin/env python
"""The lottery drum: `make demo`.

    .venv/bin/python examples/lottery_drum.py --out out/lottery
    .venv/bin/python examples/lottery_drum.py --quick --out /tmp/lottery   # seconds
    .venv/bin/python examples/lottery_drum.py --view     # watch and steer it in the browser

A hexagonal drum on a horizontal axis holds 3000 balls of two colours (material 0 on the
y < 0 side, material 1 on the other). The balls fall into the turning drum and the script
steers the run from an observer (``hidem.scenes.DrumController``): it spins the drum up,
runs it, spins it faster, slows it down, and finally brakes it so that it stops at a
chosen orientation; the balls then come to rest. On the way it writes the trajectory
(HDF5 + XDMF for ParaView) and a few PNG frames, and prints how well the colours mix.
At the end it prints the Cundall number (balls x steps / wall second) and the energy
ledger with its closure.

With ``--view`` the run is served to the browser (``hidem.view``, http://127.0.0.1:8080
unless ``--port``): the page shows it and steers it; touching the drum's spin there takes
the drum from the schedule, and the run goes on until "Stop the run" on the page (at most
120 s of simulated time).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from hidem import scenes


def mixing(sim) -> float:
    """Segregation of the colours across the drum: |fraction of colour 0 on the y < 0 side
    minus that on the y > 0 side| (1 at the start, 0 when mixed)."""
    y = sim.positions[:, 1]
    red = sim.material_indices == 0     # colour 0
    left = y < 0
    if left.all() or not left.any():
        return 1.0
    return abs(red[left].mean() - red[~left].mean())


def plan(quick: bool, balls):
    """The steering plan: (schedule [(t [s], omega [rad/s])], stop orientation [rad],
    rest time after the stop [s], frame times [s], n balls)."""
    if quick:
        n = balls or 150
        schedule = [(0.0, 0.0), (0.05, 3.0), (0.15, 5.0), (0.25, 2.0)]
        return dict(n=n, schedule=schedule, stop=math.radians(60.0), period=2 * math.pi,
                    decel=20.0, rest=0.05, frames=[0.0, 0.2], t_max=2.0, out_interval=0.05)
    n = balls or 3000
    schedule = [(0.0, 0.0), (0.5, 3.0),        # spin up while the balls fall in
                (2.0, 3.0), (2.4, 5.0),        # run, then faster: cataracting
                (3.6, 5.0), (4.0, 2.5)]        # and slower again
    # then brake (at most 2 rad/s^2) to stop with a flat side down: the hexagon's
    # orientation 0 modulo 60 degrees
    return dict(n=n, schedule=schedule, stop=0.0, period=math.pi / 3, decel=2.0,
                rest=0.5, frames=[0.0, 0.5, 2.0, 3.6, 5.0], t_max=30.0, out_interval=0.05)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/lottery", help="output folder")
    ap.add_argument("--quick", action="store_true", help="a tiny, fast version (tests)")
    ap.add_argument("--balls", type=int, default=None, help="number of balls")
    ap.add_argument("--no-png", action="store_true", help="skip the PNG frames")
    ap.add_argument("--view", action="store_true",
                    help="watch and steer the run in the browser (pip install 'hidem[view]')")
    ap.add_argument("--port", type=int, default=8080, help="the port of --view")
    a = ap.parse_args(argv)
    if a.balls is not None and a.balls < 2:
        ap.error(f"--balls {a.balls}: need at least 2 balls")
    p = plan(a.quick, a.balls)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()

    sim = scenes.lottery_drum(n_balls=p["n"], omega=0.0)
    sim.skin = 1.0 * sim.scene_info["ball_radius"]   # fast flow: a wide Verlet skin
    print(f"lottery drum: {sim.n} balls (r = {sim.scene_info['ball_radius'] * 100:.1f} cm) "
          f"in a hexagonal drum R = {sim.scene_info['drum_radius']} m, "
          f"L = {sim.scene_info['drum_length']} m; dt = {sim.dt * 1e6:.1f} us")

    ctrl = scenes.DrumController(p["schedule"], stop_orientation=p["stop"],
                                 period=p["period"], deceleration=p["decel"], verbose=True)
    ctrl.attach(sim, every=20)

    writer = sim.output(out / "lottery.h5", interval=p["out_interval"],
                        fields=("position", "velocity"))

    pngs = []
    frame_times = list(p["frames"])

    def frame(s, tag=None):
        if a.no_png:
            return
        from hidem.io.render import render_frame  # noqa: PLC0415
        name = out / f"frame_{len(pngs):02d}.png"
        st = s.wall_state(0)
        title = (tag or f"t = {s.time:.2f} s") + \
            f"   omega = {st['angular_velocity'][0]:.2f} rad/s   mixing = {mixing(s):.2f}"
        render_frame(s, name, view="side", color_by="material", walls=True,
                     size=(800, 800), title=title)
        pngs.append(name)

    status_every = 0.5 if not a.quick else 0.1
    state = {"next_status": 0.0, "rest_until": None}

    def watch(s):
        t = s.time
        while frame_times and t + 0.5 * s.dt >= frame_times[0]:
            frame_times.pop(0)
            frame(s)
        if t + 0.5 * s.dt >= state["next_status"]:
            state["next_status"] += status_every
            st = s.wall_state(0)
            print(f"  t = {t:5.2f} s  omega = {st['angular_velocity'][0]:5.2f} rad/s  "
                  f"angle = {st['angle']:7.3f} rad  mixing = {mixing(s):.3f}", flush=True)
        if ctrl.stopped:
            if state["rest_until"] is None:
                state["rest_until"] = t + p["rest"]
            elif t >= state["rest_until"]:
                s.stop()

    sim.attach(watch, every=max(1, int(round(0.01 / sim.dt))))
    view = None
    if a.view:
        import hidem.view  # noqa: PLC0415
        view = hidem.view.serve(sim, every=50, port=a.port, colour="material",
                                out=out / "view")
        state["rest_until"] = math.inf        # the page ends the run ("Stop the run")
        p["t_max"] = 120.0                    # at most (the trajectory grows with it)
    frame(sim, "start")
    try:
        res = sim.run(duration=p["t_max"], progress=False)
    finally:
        if view is not None:
            view.close()
    frame(sim, "stopped")
    writer.close()

    e = sim.energies()
    target = ctrl.target
    reached = ctrl.stop_angle_reached
    scale = e["boundary_work"] + abs(e["reference"]) + 1e-300
    wall = time.perf_counter() - wall0
    print()
    print("summary")
    print(f"  balls {sim.n}, steps {res['steps']}, simulated {sim.time:.2f} s, "
          f"stepping {res['seconds']:.1f} s wall, total {wall:.1f} s wall")
    print(f"  Cundall number  {res['cundall_number']:.3g} particle-steps/s "
          f"(balls x steps / wall second of sim.run)")
    if reached is not None:
        print(f"  drum stopped at {reached:.4f} rad turned (target {target:.4f} rad = "
              f"{math.degrees(target):.1f} deg; error {reached - target:+.2e} rad), "
              f"at t = {ctrl.stop_time:.2f} s")
    else:
        print("  drum did not stop within the time limit")
    print(f"  mixing (0 = mixed, 1 = segregated): {mixing(sim):.3f}")
    print("  energy ledger [J]:")
    for k in ("kinetic", "rotational", "elastic", "potential", "reference",
              "boundary_work", "damping", "friction", "external_work"):
        print(f"    {k:14s} {e[k]:12.5g}")
    print(f"    closure error  {e['closure_error']:12.5g}  "
          f"({e['closure_error'] / scale:.2%} of boundary work + |reference|)")
    xmf = Path(writer.path).with_suffix(".xmf")
    walls_xmf = xmf.with_name(xmf.stem + "_walls.xmf")
    print(f"  wrote {writer.path} ({writer.frames} frames), {xmf}, {walls_xmf} "
          f"and {len(pngs)} PNG frames in {out}/")
    print(f"  open {xmf} and {walls_xmf} in ParaView (File > Open, the default reader)")
    sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
