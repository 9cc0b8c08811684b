#!/usr/bin/env python
"""Cundall number of hidem on one core: particles x steps per wall-clock second.

    .venv/bin/python bench/cundall.py --n 10000
    .venv/bin/python bench/cundall.py --n 100000 --law linear --frictionless

The scene is ``hidem.scenes.dense_box(n)``: n equal spheres (r = 1 mm, E = 50 MPa) at
rest under gravity in a box of rigid planes, Hertz-Mindlin with friction 0.5 by default,
about 6 contacts per sphere. The settled packing comes from the cache (bench/results/);
when it is missing it is made first in a separate process, so that neither its time nor
its memory counts here.

Method: build the scene (timed apart), compute the first force phase (``prepare``,
excluded), run a short warm-up that also calibrates the step rate (excluded), then time
``--repeats`` runs of the same number of steps, chosen so that each takes at least
``--min-seconds`` (or ``--steps``). The Cundall number is n x steps / seconds of each
timed run as ``Simulation.run`` reports it (its wall clock around the stepping loop);
the median over the repeats is reported. One thread (OMP_NUM_THREADS=1; ``--threads T``
runs T OpenMP threads over the sub-regions, e.g. ``--regions 8 --threads 2``). The CPU
time of the process over the same runs is reported beside it (cundall_number_cpu): on a
loaded machine the wall-clock figure drops while the CPU-time one does not.

Variants of the same scene: ``--frictionless`` (friction 0 on the same settled packing:
no tangential history kept and no rotation integrated), ``--no-rotation`` (rotation off with friction, where the
core offers it), ``--law linear`` (linear spring-dashpot, kn = 1e4 N/m; its own settled
packing), ``--regions K`` (internal division into K sub-regions, computed serially), ``--order``
(memory order of the spheres: morton (default), none = as constructed, random).

The last line of the output is one JSON object: n, steps, seconds, cundall_number,
peak_rss_bytes, bytes_per_particle (peak RSS / n), contacts_per_particle, law, regions,
bytes_per_card, cards_per_particle and more (see ``result`` below).
"""

from __future__ import annotations

import argparse
import inspect
import os
import subprocess
import sys
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE))
import _common  # noqa: E402  (first: one thread before numpy/hidem load)

import numpy as np  # noqa: E402

import hidem  # noqa: E402
from hidem import scenes  # noqa: E402


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{s!r} must be >= 1")
    return v


def _positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{s!r} must be > 0")
    return v


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=_positive_int, default=10000, help="number of spheres")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help="steps per timed run (default: enough for --min-seconds)")
    p.add_argument("--law", choices=sorted(hidem.LAWS), default="hertz")
    p.add_argument("--frictionless", action="store_true",
                   help="friction 0 (no tangential history, no rotation)")
    p.add_argument("--no-rotation", action="store_true",
                   help="do not integrate rotations (needs core support with friction)")
    p.add_argument("--regions", type=_positive_int, default=1,
                   help="internal division into K sub-regions")
    p.add_argument("--threads", type=_positive_int, default=1,
                   help="OpenMP threads over the sub-regions (needs --regions >= threads; "
                        "default 1: the per-core figure)")
    p.add_argument("--repeats", type=_positive_int, default=3, help="timed runs")
    p.add_argument("--min-seconds", type=_positive_float, default=4.0,
                   help="least wall time of each timed run [s] (default 4; 3 runs >= 12 s)")
    p.add_argument("--friction", type=float, default=0.5, help="Coulomb friction")
    p.add_argument("--radius", type=_positive_float, default=1.0e-3, help="radius [m]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--block", type=_positive_int, default=10000,
                   help="largest n settled directly; larger n tiles a settled block")
    p.add_argument("--order", choices=["morton", "none", "random"], default="morton",
                   help="memory order of the spheres (dense_box order=; default morton)")
    p.add_argument("--kernel", choices=["batched", "scalar"], default="batched",
                   help="pair contact kernel (Simulation.kernel; scalar: the reference, "
                        "for A/B in one build)")
    p.add_argument("--cache-dir", default=None, help="default bench/results/")
    p.add_argument("--quiet", action="store_true", help="only the JSON line")
    a = p.parse_args(argv)
    if a.cache_dir is None:
        a.cache_dir = str(_common.repo_root() / "bench" / "results")
    # the packing: the friction it settled with (variants keep the default scene's)
    a.packing_friction = a.friction
    if a.frictionless:
        a.friction = 0.0
    if not (a.friction >= 0):
        p.error(f"--friction {a.friction} must be >= 0")
    if a.seed < 0:
        p.error(f"--seed {a.seed} must be >= 0")
    if a.threads > 1 and a.regions < a.threads:
        p.error(f"--threads {a.threads} needs --regions >= {a.threads} (the threads share "
                f"out the sub-regions of the internal division)")
    return a


def _core_has_rotation_switch(sim) -> bool:
    return "rotation" in inspect.signature(hidem.Simulation).parameters or \
        isinstance(getattr(type(sim), "rotation", None), property)


def ensure_cache(a, say) -> bool:
    """Settle the block in a child process when it is not cached; True if it was."""
    f = scenes.dense_box_cache_file(a.n, a.radius, a.law, a.packing_friction, a.seed,
                                    a.cache_dir, a.block)
    if f.exists():
        return True
    say(f"settling the packing (not cached yet) in a child process -> {f}")
    code = ("import sys; sys.path.insert(0, %r); import _common; from hidem import scenes; "
            "s = scenes.dense_box(%d, radius=%r, law=%r, friction=%r, seed=%d, "
            "cache_dir=%r, block=%d, verbose=%r); "
            "print('settled in %%.1f s' %% s.scene_info['settle_seconds'])"
            % (str(_HERE), a.n, a.radius, a.law, a.packing_friction,
               a.seed, a.cache_dir, a.block, not a.quiet))
    # run from bench/ so that '' on sys.path is not the source tree's uncompiled hidem/
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(_HERE),
                   stdout=sys.stderr if a.quiet else None)
    return False


def main(argv=None) -> int:
    a = parse_args(argv)

    def say(msg):
        if not a.quiet:
            print(msg, flush=True)

    rss_import = _common.current_rss_bytes()
    was_cached = ensure_cache(a, say)

    t0 = time.perf_counter()
    sim = scenes.dense_box(a.n, radius=a.radius, law=a.law, friction=a.friction,
                           packing_friction=a.packing_friction, seed=a.seed,
                           cache_dir=a.cache_dir, block=a.block, order=a.order)
    rotation = a.friction > 0
    if a.no_rotation:
        if _core_has_rotation_switch(sim):
            sim.rotation = False
            rotation = False
        elif a.friction == 0:
            rotation = False   # frictionless contacts never integrate rotation
        else:
            print("error: --no-rotation with friction: this hidem core has no switch to "
                  "turn rotation off (it integrates rotations whenever a contact has "
                  "friction or rolling friction). Use --frictionless, or add a rotation "
                  "setting to the core.", file=sys.stderr)
            return 2
    sim.kernel = a.kernel
    if a.regions != 1:
        sim.regions = a.regions
    if a.threads != 1:
        sim.threads = a.threads
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.prepare()
    prepare_s = time.perf_counter() - t0
    c0 = sim.counts()
    z = (2.0 * c0["pair_contacts"] + c0["wall_contacts"]) / sim.n
    tx, ty = sim.scene_info["tiles"]
    say(f"scene: dense_box n = {sim.n}, {tx} x {ty} tile(s) of "
        f"{sim.scene_info['block_n']}, order = {a.order}, law = {a.law}, "
        f"friction = {a.friction:g} (packing settled with {a.packing_friction:g}), "
        f"rotation = {rotation}, regions = {sim.regions}, threads = {sim.threads}, dt = {sim.dt:.3g} s, "
        f"contacts/particle = {z:.3f}; built in {build_s:.1f} s "
        f"(cache {'hit' if was_cached else 'made now'}), first force phase {prepare_s:.2f} s")

    # warm-up and calibration (not timed)
    w = max(5, min(500, int(2e6 // sim.n)))
    res = sim.run(steps=w, progress=False)
    rate = res["steps"] / max(res["seconds"], 1e-9)
    steps = a.steps if a.steps is not None else max(10, int(np.ceil(rate * a.min_seconds)))
    say(f"warm-up: {w} steps at {rate:.3g} steps/s; timing {a.repeats} x {steps} steps")

    runs = []
    for k in range(a.repeats):
        reb0 = sim.counts()["rebuilds"]
        cpu0 = time.process_time()
        r = sim.run(steps=steps, progress=False)
        cpu = time.process_time() - cpu0
        runs.append({"seconds": r["seconds"], "cundall_number": r["cundall_number"],
                     "cpu_seconds": cpu, "rebuilds": sim.counts()["rebuilds"] - reb0})
        say(f"  run {k + 1}: {r['seconds']:.2f} s wall ({cpu:.2f} s CPU), Cundall number "
            f"{r['cundall_number']:.4g} (CPU-time based {sim.n * steps / cpu:.4g}), "
            f"{runs[-1]['rebuilds']} rebuilds")
    secs = _common.median(r["seconds"] for r in runs)
    cundall = _common.median(r["cundall_number"] for r in runs)
    cpu_secs = _common.median(r["cpu_seconds"] for r in runs)

    c = sim.counts()
    mem = sim.memory()
    n = sim.n
    e = sim.energies()
    v = sim.velocities
    scale = float(sim.masses.sum()) * 9.81 * 2.0 * a.radius
    peak = _common.peak_rss_bytes()
    core_bytes = sum(mem[k] for k in ("particles", "card_pool", "chain_heads", "division"))
    result = {
        "n": n, "steps": steps, "seconds": secs, "cundall_number": cundall,
        "peak_rss_bytes": peak, "bytes_per_particle": peak / n,
        "contacts_per_particle": (2.0 * c["pair_contacts"] + c["wall_contacts"]) / n,
        "law": a.law, "regions": int(np.prod(sim.regions)), "threads": sim.threads,
        "bytes_per_card": mem["bytes_per_card"], "cards_per_particle": c["cards"] / n,
        "friction": a.friction, "packing_friction": a.packing_friction,
        "rotation": rotation, "order": a.order, "kernel": a.kernel, "repeats": a.repeats,
        "cundall_numbers": [r["cundall_number"] for r in runs],
        "seconds_each": [r["seconds"] for r in runs],
        "cpu_seconds": cpu_secs, "cundall_number_cpu": n * steps / cpu_secs,
        "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "rebuilds_each": [r["rebuilds"] for r in runs],
        "contacts_per_particle_start": z,
        "rss_after_import_bytes": rss_import,
        "rss_increment_per_particle": (peak - rss_import) / n,
        "core_bytes": core_bytes, "core_bytes_per_particle": core_bytes / n,
        "cells_peak_bytes": mem["cells_peak"],
        "dt": sim.dt, "tiles": [tx, ty], "block_n": sim.scene_info["block_n"],
        "cache_hit": was_cached, "build_seconds": build_s, "prepare_seconds": prepare_s,
        "kinetic_over_nmgd_end": (e["kinetic"] + e["rotational"]) / scale,
        "vmax_end": float(np.abs(v).max()) if n else 0.0,
        "machine": _common.machine_info(),
    }
    if not a.quiet:
        _common.print_table(
            [[n, a.law, a.friction, rotation, result["regions"],
              result["contacts_per_particle"], steps, secs, cundall, peak / 2 ** 20,
              result["bytes_per_particle"], result["core_bytes_per_particle"],
              mem["bytes_per_card"], result["cards_per_particle"]]],
            header=["n", "law", "mu", "rot", "regions", "contacts/p", "steps", "s (median)",
                    "Cundall", "peak RSS MiB", "B/particle", "core B/p", "B/card",
                    "cards/p"])
    sim.close()
    _common.print_json_last(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
