#!/usr/bin/env python
"""Side-by-side benchmark: one scene in hidem, LIGGGHTS and LAMMPS, one after another.

    .venv/bin/python bench/peers.py --scene dense --n 100000            # ~10 min in all
    .venv/bin/python bench/peers.py --scene dense --n 1000000 --steps 1000 --repeats 1
    .venv/bin/python bench/peers.py --scene flow --n 100000
    .venv/bin/python bench/peers.py --scene dense --n 2000 --steps 200 --quiet   # smoke

Same particles, contact law (Hertz-Mindlin: Hertz normal force with the restitution
damping, Mindlin tangential spring with history, tangential damping, Coulomb friction),
rigid planar walls, gravity, time step, skin and step count in every code; the peers' input
scripts are written from the templates in bench/peers/ by bench/peers_lib.py (parameter
mapping and caveats: bench/peers/README.md).

Scenes
  dense  ``hidem.scenes.dense_box(n)``: a packing settled under gravity in a box of rigid
         planes (about 6 contacts per sphere), E = 50 MPa, nu = 0.25, rho = 2650 kg/m^3,
         e = 0.5, mu = 0.5, r = 1 mm, dt = 0.1 t_Rayleigh = 3.94 us, skin 0.2 r. Every code
         starts from the same positions (in the same order), velocities zero and no
         tangential history. Default 5000 steps.
  flow   ``peers_lib.flow_scene(n)``: a loose jittered lattice (solid fraction 0.24) that
         collapses and flows onto the floor of a closed box under gravity: the verified
         scene of bench/peers/README.md, widened (E = 10 MPa, rho = 2500, e = 0.5, mu = 0.5,
         dt = 0.15 t_Rayleigh = 1.28e-5 s, skin 0.1 d). Default 15000 steps (0.19 s: the
         fall, the impact and most of the settling).

Measured alike for the three codes, each in its own process on one thread
(OMP_NUM_THREADS=1, no MPI ranks): seconds = the stepping loop only (the peers' own
"Loop time", hidem's ``Simulation.run`` wall clock; set-up, reading the data and the first
force evaluation excluded; the kinetic energy is sampled every --thermo-every steps in all
three), Cundall number = n x steps / seconds, peak RSS = ru_maxrss of the process,
bytes_per_particle = peak RSS / n (and "net" = less the idle process: the executable with
its libraries, or Python + numpy + hidem). The CPU time of the loop is measured too
(``cundall_number_cpu``): on a loaded machine the wall-clock figure drops while the CPU-time
one hardly does. With --repeats K each code runs K times (interleaved); the best (highest)
Cundall number is reported, the median beside it.

Physics agreement (printed, and in the JSON under "physics"): the kinetic-energy history of
each code at the same steps, the final packing fraction, the contacts per particle and the
mean overlap of the final packing, and the final positions (RMS displacement from the
start; RMS difference between codes), with the tolerances of TOLERANCES below; hidem is
held to them against each peer, and the peers' agreement with each other is shown beside.

The last line of the output is one JSON object: scene, n, steps, codes (each code's
cundall_number, peak_rss_bytes, bytes_per_particle, ...), ratios (hidem/peer), physics,
agreement, hidem_build (git commit of the hidem build in use), machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, _HERE)
import _common  # noqa: E402  (first: one thread)

import numpy as np  # noqa: E402

import peers_lib as pl  # noqa: E402

CODES = ("hidem", "liggghts", "lammps")
DEFAULT_STEPS = {"dense": 5000, "flow": 15000}

#: Agreement tolerances, hidem against each peer (justified in docs/performance.md by the
#: peers' agreement with each other, which is printed beside).
TOLERANCES = {
    "dense": {
        # the bed hardly moves (RMS displacement ~6e-5 r in 5000 steps; KE ~1e-10 of
        # n m g d, noise): compare the packing and the small motion itself. The peers agree
        # with each other 10 to 1000 times better than these bounds (docs/performance.md).
        "contacts_per_particle_rel": 1e-3,   # relative difference of z = (2 pairs + walls)/n
        "mean_overlap_rel": 1e-3,            # relative difference of the mean pair overlap
        "packing_fraction_abs": 1e-4,
        "rms_displacement_rel": 0.05,        # RMS |x_end - x_start| of the two codes, relative
        "position_difference_over_displacement": 0.1,  # RMS |x_hidem - x_peer| / RMS displ.
        "ke_max_over_peak": 0.02,            # the KE noise itself, max |dKE| / peak KE
    },
    "flow": {
        "ke_max_over_peak": 0.05,            # max |KE_hidem - KE_peer| / peak KE
        "ke_mean_over_peak": 0.01,           # mean of the same over the history
        "packing_fraction_abs": 0.01,
        # (contacts per particle of a bed still flowing count transient collisions: shown,
        # not held to a tolerance)
    },
}


def _positive_int(s: str) -> int:
    try:
        v = int(float(s)) if ("e" in s.lower()) else int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{s!r} must be >= 1")
    return v


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", choices=["dense", "flow"], default="dense")
    p.add_argument("--n", type=_positive_int, default=100000, help="number of spheres")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help=f"steps of the timed run (default {DEFAULT_STEPS})")
    p.add_argument("--dt", type=float, default=None,
                   help="time step [s] (default: dense 0.1 t_Rayleigh = 3.94e-6 s; flow "
                        "0.15 t_Rayleigh = 1.28e-5 s)")
    p.add_argument("--skin", type=float, default=None,
                   help="neighbour skin [m] (default: dense 0.2 r, flow 0.2 r = 0.1 d)")
    p.add_argument("--thermo-every", type=_positive_int, default=None,
                   help="steps between kinetic-energy samples (default steps / 100)")
    p.add_argument("--repeats", type=_positive_int, default=1,
                   help="runs of each code (best Cundall number reported, median beside)")
    p.add_argument("--codes", default=",".join(CODES),
                   help="comma-separated subset of hidem,liggghts,lammps")
    p.add_argument("--out", default=os.path.join(os.environ.get("TMPDIR", "/tmp"),
                                                 "hidem_peers_bench"),
                   help="work directory (input scripts, logs, dumps)")
    p.add_argument("--save", default=None,
                   help="also write the full summary (KE histories included) to this JSON")
    p.add_argument("--no-install", action="store_true",
                   help="do not apt-get install missing peers")
    p.add_argument("--timeout", type=float, default=None, help="per run [s]")
    p.add_argument("--cache-dir", default=None, help="dense_box cache (default bench/results/)")
    p.add_argument("--hidem-python", default=None,
                   help="Python with hidem installed (default $HIDEM_PYTHON or .venv)")
    p.add_argument("--quiet", action="store_true", help="only the JSON line")
    a = p.parse_args(argv)
    a.codes = [c.strip() for c in a.codes.split(",") if c.strip()]
    bad = [c for c in a.codes if c not in CODES]
    if bad or not a.codes:
        p.error(f"--codes {bad or a.codes}: choose from {','.join(CODES)}")
    if a.steps is None:
        a.steps = DEFAULT_STEPS[a.scene]
    if a.thermo_every is None:
        a.thermo_every = max(1, a.steps // 100)
    if a.cache_dir is None:
        a.cache_dir = os.path.join(os.path.dirname(_HERE), "bench", "results")
    a.hidem_python = a.hidem_python or pl.hidem_python()
    return a


# --------------------------------------------------------------------------- scenes

def dense_scene(n, steps, thermo_every, cache_dir, python, workdir) -> dict:
    """scenes.dense_box(n) as a peers_lib scene dict (made by the hidem Python in a child,
    so this process needs numpy only and its memory stays out of every measurement)."""
    os.makedirs(workdir, exist_ok=True)
    f = os.path.join(workdir, f"dense_{n}.npz")
    code = (
        "import sys, json, numpy as np; sys.path.insert(0, %r); import _common\n"
        "from hidem import scenes\n"
        "s = scenes.dense_box(%d, cache_dir=%r)\n"
        "m = s.materials[0]\n"
        "np.savez(%r, pos=s.positions, radius=s.radii, box_hi=s.scene_info['box_hi'],\n"
        "         box_lo=s.scene_info['box_lo'], dt=s.dt, skin=s.skin,\n"
        "         gravity=s.gravity, mat=np.array([m.young, m.poisson, m.density,\n"
        "         m.restitution, m.friction]), info=json.dumps({'tiles': list(s.scene_info['tiles']),\n"
        "         'block_n': s.scene_info['block_n'], 'order': s.scene_info.get('order'),\n"
        "         'cache_file': s.scene_info['cache_file'], 'walls': len(s.walls)}))\n"
        % (_HERE, n, cache_dir, f))
    subprocess.run([python, "-c", code], check=True, cwd=_HERE, env=pl._run_env())
    with np.load(f) as z:
        young, poisson, density, restitution, friction = (float(x) for x in z["mat"])
        lo, hi = z["box_lo"], z["box_hi"]
        sc = {"n": n, "pos": np.array(z["pos"]), "radius": np.array(z["radius"]),
              "vel": np.zeros((n, 3)), "density": density, "young": young,
              "poisson": poisson, "restitution": restitution, "friction": friction,
              "box": tuple((float(lo[k]), float(hi[k])) for k in range(3)),
              "open_top": False, "gravity": np.array(z["gravity"], dtype=float),
              "dt": float(z["dt"]), "skin": float(z["skin"]), "steps": steps,
              "thermo_every": thermo_every, "initial_overlap": 0.2,
              "info": json.loads(str(z["info"]))}
    if sc["info"]["walls"] != 6:
        raise RuntimeError(f"dense_box has {sc['info']['walls']} walls, expected the 6 planes")
    return sc


#: dense scene time step in Rayleigh times: fixed, not hidem's dt="auto" (which follows the
#: core's critical-step estimate and changed while the core was being optimised)
DENSE_DT_RAYLEIGH = 0.1
#: flow scene time step in Rayleigh times (0.2, the peers' verification runs, is refused by
#: hidem's critical-step check since the core's estimate changed: 1.7046e-5 s < 0.2 t_R)
FLOW_DT_RAYLEIGH = 0.15


def make_scene(a) -> dict:
    if a.scene == "dense":
        sc = dense_scene(a.n, a.steps, a.thermo_every, a.cache_dir, a.hidem_python, a.out)
        sc["hidem_auto_dt"] = sc["dt"]
        sc["dt"] = DENSE_DT_RAYLEIGH * pl.rayleigh_time(sc["radius"], sc["density"],
                                                         sc["young"], sc["poisson"])
        sc["skin"] = 0.2 * float(np.median(sc["radius"]))
    else:
        sc = pl.flow_scene(n=a.n, steps=a.steps, thermo_every=a.thermo_every,
                           dt_rayleigh=FLOW_DT_RAYLEIGH)
        sc["initial_overlap"] = 0.01
    # The time step is the benchmark's, the same in every code: hidem's own critical-step
    # check (a guard whose estimate the core's developers keep refining, and which refused
    # 0.2 and then 0.15 t_Rayleigh for the flow scene during this work) is turned off, and
    # its estimate is reported beside (codes.hidem.critical_dt). The energy guard stays on.
    sc["check_dt"] = False
    if a.dt is not None:
        sc["dt"] = float(a.dt)
    if a.skin is not None:
        sc["skin"] = float(a.skin)
    return sc


# --------------------------------------------------------------------------- analysis

def _bed_fractions(pos, r, box):
    phi = pl.packing_fraction(pos, r, box)
    d = 2.0 * float(np.mean(r))
    zt = float(np.sort(pos[:, 2])[-max(1, len(pos) // 20):].mean())
    core = None
    if zt - box[2][0] > 8 * d:
        core = pl.packing_fraction(pos, r, box, z_range=(box[2][0] + 2 * d, zt - 2 * d))
    return phi, core


def physics(sc, res) -> dict:
    """Per-code physics figures and pairwise comparisons of the first run of each code."""
    r = sc["radius"]
    rm = float(np.mean(r))
    box = sc["box"]
    pos0 = np.asarray(sc["pos"], dtype=float)
    out = {"start": pl.contact_stats(pos0, r, box), "codes": {}, "pairs": {}}
    out["start"]["packing_fraction"], out["start"]["packing_fraction_core"] = \
        _bed_fractions(pos0, r, box)
    for code, rr in res.items():
        p = rr["final_positions"]
        ke = rr["ke_history"]
        phi, core = _bed_fractions(p, r, box)
        cs = pl.contact_stats(p, r, box)
        k = int(np.argmax(ke["ke"]))
        out["codes"][code] = {
            "packing_fraction": phi, "packing_fraction_core": core, **cs,
            "rms_displacement_over_r": float(np.sqrt(np.mean(np.sum((p - pos0) ** 2, 1))) / rm),
            "max_displacement_over_r": float(np.sqrt(np.max(np.sum((p - pos0) ** 2, 1))) / rm),
            "ke_peak": float(ke["ke"][k]), "ke_peak_time": float(ke["time"][k]),
            "ke_end": float(ke["ke"][-1]), "ke_rot_end": float(ke["ke_rot"][-1]),
            "ke_mean": float(np.mean(ke["ke"])),
        }
    codes = list(res)
    for i, a in enumerate(codes):
        for b in codes[i + 1:]:
            ka, kb = res[a]["ke_history"], res[b]["ke_history"]
            common, ia, ib = np.intersect1d(ka["step"], kb["step"], return_indices=True)
            xa, xb = ka["ke"][ia], kb["ke"][ib]
            peak = max(float(xa.max()), float(xb.max()), 1e-300)
            dx = np.sqrt(np.sum((res[a]["final_positions"] - res[b]["final_positions"]) ** 2, 1))
            ca, cb = out["codes"][a], out["codes"][b]
            out["pairs"][f"{a}-{b}"] = {
                "ke_samples": int(len(common)),
                "ke_max_over_peak": float(np.max(np.abs(xa - xb)) / peak),
                "ke_mean_over_peak": float(np.mean(np.abs(xa - xb)) / peak),
                "ke_mean_rel": float(abs(xa.mean() - xb.mean()) / max(xa.mean(), xb.mean(), 1e-300)),
                "packing_fraction_abs": abs(ca["packing_fraction"] - cb["packing_fraction"]),
                "contacts_per_particle_rel": abs(ca["contacts_per_particle"] - cb["contacts_per_particle"])
                / max(cb["contacts_per_particle"], 1e-300),
                "mean_overlap_rel": abs(ca["mean_overlap_over_r"] - cb["mean_overlap_over_r"])
                / max(cb["mean_overlap_over_r"], 1e-300),
                "rms_position_difference_over_r": float(np.sqrt(np.mean(dx ** 2)) / rm),
                "rms_displacement_rel": abs(ca["rms_displacement_over_r"] - cb["rms_displacement_over_r"])
                / max(cb["rms_displacement_over_r"], 1e-300),
                "position_difference_over_displacement": float(np.sqrt(np.mean(dx ** 2)) / rm)
                / max(0.5 * (ca["rms_displacement_over_r"] + cb["rms_displacement_over_r"]), 1e-300),
                "max_position_difference_over_r": float(dx.max() / rm),
            }
    return out


def agreement(scene_kind, phys) -> dict:
    """hidem against each peer, per tolerance: {pair: {quantity: [value, tol, ok]}, ok}."""
    tol = TOLERANCES[scene_kind]
    out = {}
    for pair, v in phys["pairs"].items():
        checks = {q: [v[q], t, bool(v[q] <= t)] for q, t in tol.items()}
        out[pair] = {"checks": checks, "ok": all(c[2] for c in checks.values())}
    hid = [v["ok"] for k, v in out.items() if k.startswith("hidem-")]
    return {"tolerances": tol, "pairs": out, "hidem_agrees": all(hid) if hid else None}


# --------------------------------------------------------------------------- summary

def _summarise(code, runs) -> dict:
    best = max(runs, key=lambda r: r["cundall_number"])
    cns = [r["cundall_number"] for r in runs]
    cpu = [r["loop_cpu_seconds"] for r in runs if r.get("loop_cpu_seconds")]
    cn_cpu = [best["n"] * best["steps"] / c for c in cpu if c > 0]
    return {
        "version": best["version"], "n": best["n"], "steps": best["steps"],
        "cundall_number": best["cundall_number"],
        "cundall_number_median": _common.median(cns), "cundall_numbers": cns,
        "seconds": best["seconds"], "seconds_each": [r["seconds"] for r in runs],
        "cundall_number_cpu": max(cn_cpu) if cn_cpu else None,
        "loop_cpu_seconds_each": cpu,
        "cpu_share_each": [r["loop_cpu_seconds"] / r["seconds"] if r.get("loop_cpu_seconds")
                           else None for r in runs],
        "peak_rss_bytes": max(r["peak_rss_bytes"] for r in runs),
        "bytes_per_particle": max(r["peak_rss_bytes"] for r in runs) / best["n"],
        "baseline_rss_bytes": best["baseline_rss_bytes"],
        "bytes_per_particle_net": max(r["bytes_per_particle_net"] for r in runs),
        "reported_mbytes": best.get("reported_mbytes"),
        "process_seconds_each": [r["process_seconds"] for r in runs],
        "deterministic": bool(all(np.array_equal(r["final_positions"], runs[0]["final_positions"])
                                  for r in runs)),
        "workdir": best["workdir"],
        # hidem: the build of each run (the installed core may be rebuilt meanwhile)
        "core_built_each": [r.get("core_built_this_run") for r in runs] if code == "hidem"
        else None,
    }


def _fmt(x, spec=".4g"):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x, spec)


def main(argv=None) -> int:
    a = parse_args(argv)

    def say(msg=""):
        if not a.quiet:
            print(msg, flush=True)

    found = pl.ensure_peers(install=not a.no_install)
    missing = {}
    for code in ("liggghts", "lammps"):
        if code in a.codes and not found.get(code):
            missing[code] = (f"{code} not found (apt-get install -y {pl.PACKAGES[code]}; "
                             f"tried {', '.join(pl.EXECUTABLES[code])})")
            say(f"{code}: MISSING, skipped: {missing[code]}")
    codes = [c for c in a.codes if c not in missing]
    build = pl.hidem_build_info(a.hidem_python) if "hidem" in codes else None
    if build and "error" in build:
        missing["hidem"] = build["error"]
        codes.remove("hidem")
        say(f"hidem: MISSING, skipped: {build['error']}")

    t0 = time.perf_counter()
    sc = make_scene(a)
    say(f"scene {a.scene}: n = {sc['n']}, steps = {a.steps}, dt = {sc['dt']:.6g} s, "
        f"skin = {sc['skin']:.4g} m, box = {[tuple(round(v, 5) for v in b) for b in sc['box']]}, "
        f"E = {sc['young']:.3g} Pa, nu = {sc['poisson']}, rho = {sc['density']}, "
        f"e = {sc['restitution']}, mu = {sc['friction']}, rigid walls, "
        f"KE every {a.thermo_every} steps (made in {time.perf_counter() - t0:.1f} s)"
        + (f"; hidem's dt='auto' would be {sc['hidem_auto_dt']:.4g} s" if "hidem_auto_dt" in sc
           else ""))
    if build:
        say(f"hidem build: commit {build.get('commit')} ({build.get('commit_date')}), core "
            f"{build.get('file')} built {build.get('core_built')}"
            + (f"; core sources modified in the working tree: "
               f"{', '.join(build['core_sources_modified'])}"
               if build.get("core_sources_modified") else ""))
    for code in codes:
        if code != "hidem":
            say(f"{code}: {pl.peer_version(code, found[code])} ({found[code]})")

    runs = {c: [] for c in codes}
    workroot = os.path.join(a.out, f"{a.scene}_{a.n}")
    for k in range(a.repeats):
        for code in codes:
            w = os.path.join(workroot, code)
            t1 = time.perf_counter()
            r = pl.run_code(code, sc, w, timeout=a.timeout,
                            **({"python": a.hidem_python} if code == "hidem" else {}))
            if k > 0:   # physics from the first run; keep memory bounded at large n
                r.pop("final_velocities", None)
            runs[code].append(r)
            lc = r.get("loop_cpu_seconds")
            say(f"  run {k + 1}/{a.repeats} {code:8s}: loop {r['seconds']:.2f} s "
                f"(CPU {_fmt(lc, '.2f')} s), Cundall {r['cundall_number']:.4g}, "
                f"peak RSS {r['peak_rss_bytes'] / 2 ** 20:.1f} MiB; process "
                f"{time.perf_counter() - t1:.1f} s; load {os.getloadavg()[0]:.2f}")

    summ = {c: _summarise(c, runs[c]) for c in codes}
    if "hidem" in codes:
        hh = runs["hidem"][0]["hidem"]
        summ["hidem"]["critical_dt"] = hh.get("critical_dt")
        summ["hidem"]["energy_closure"] = hh.get("energy_closure")
        summ["hidem"]["contacts_per_particle_start"] = (
            2.0 * hh["counts_start"]["pair_contacts"] + hh["counts_start"]["wall_contacts"]) / sc["n"]
        say(f"hidem: its own critical-step estimate {hh.get('critical_dt'):.4g} s (check_dt off: "
            f"dt = {sc['dt']:.4g} s in every code), energy closure {hh.get('energy_closure'):.3g} J, "
            f"{hh['counts']['rebuilds']} rebuilds, {hh['memory']['bytes_per_card']} B/card")
    first = {c: runs[c][0] for c in codes}
    phys = physics(sc, first)
    agree = agreement(a.scene, phys)

    # ------------------------------------------------------------------ table
    hdr = ["code", "runs", "loop s (best)", "Cundall (best)", "Cundall (median)",
           "Cundall/CPU-s", "CPU share", "peak RSS MiB", "B/particle", "net B/particle"]
    rows = []
    for c in codes:
        s = summ[c]
        share = [x for x in s["cpu_share_each"] if x]
        rows.append([c, len(runs[c]), _fmt(s["seconds"], ".2f"), _fmt(s["cundall_number"]),
                     _fmt(s["cundall_number_median"]), _fmt(s["cundall_number_cpu"]),
                     _fmt(min(share), ".2f") + "-" + _fmt(max(share), ".2f") if share else "-",
                     _fmt(s["peak_rss_bytes"] / 2 ** 20, ".1f"),
                     _fmt(s["bytes_per_particle"], ".0f"), _fmt(s["bytes_per_particle_net"], ".0f")])
    say()
    if not a.quiet:
        _common.print_table(rows, header=hdr)
    ratios = {}
    if "hidem" in codes:
        h = summ["hidem"]
        for c in codes:
            if c == "hidem":
                continue
            p = summ[c]
            ratios[f"hidem/{c}"] = {
                "cundall_number": h["cundall_number"] / p["cundall_number"],
                "cundall_number_median": h["cundall_number_median"] / p["cundall_number_median"],
                "cundall_number_cpu": (h["cundall_number_cpu"] / p["cundall_number_cpu"]
                                       if h["cundall_number_cpu"] and p["cundall_number_cpu"]
                                       else None),
                "peak_rss_bytes": h["peak_rss_bytes"] / p["peak_rss_bytes"],
                "bytes_per_particle": h["bytes_per_particle"] / p["bytes_per_particle"],
                "bytes_per_particle_net": h["bytes_per_particle_net"] / p["bytes_per_particle_net"],
            }
        say()
        for k, v in ratios.items():
            say(f"{k}: Cundall x{v['cundall_number']:.2f} (median x{v['cundall_number_median']:.2f}, "
                f"per CPU second x{_fmt(v['cundall_number_cpu'], '.2f')}), peak RSS "
                f"x{v['peak_rss_bytes']:.2f}, bytes/particle x{v['bytes_per_particle']:.2f} "
                f"(net x{v['bytes_per_particle_net']:.2f})")

    # ------------------------------------------------------------------ physics
    say()
    say("kinetic energy [J] (translational + rotational) at the same steps:")
    steps_common = None
    for c in codes:
        s = set(first[c]["ke_history"]["step"].tolist())
        steps_common = s if steps_common is None else steps_common & s
    steps_common = sorted(steps_common or [])
    if steps_common:
        pick = [steps_common[i] for i in
                sorted(set(np.linspace(0, len(steps_common) - 1, 11).astype(int).tolist()))]
        krows = []
        for st in pick:
            row = [st, _fmt(st * sc["dt"], ".5f")]
            for c in codes:
                kh = first[c]["ke_history"]
                row.append(_fmt(float(kh["ke"][np.searchsorted(kh["step"], st)]), ".6g"))
            krows.append(row)
        if not a.quiet:
            _common.print_table(krows, header=["step", "t [s]"] + list(codes))
    say()
    st = phys["start"]
    say(f"start: packing fraction {st['packing_fraction']:.4f}"
        + (f" (core {st['packing_fraction_core']:.4f})" if st["packing_fraction_core"] else "")
        + f", contacts/particle {st['contacts_per_particle']:.4f}, mean overlap "
          f"{st['mean_overlap_over_r']:.4g} r")
    prow = []
    for c in codes:
        v = phys["codes"][c]
        prow.append([c, _fmt(v["packing_fraction"], ".4f"), _fmt(v["packing_fraction_core"], ".4f"),
                     _fmt(v["contacts_per_particle"], ".4f"), _fmt(v["mean_overlap_over_r"], ".5g"),
                     _fmt(v["rms_displacement_over_r"], ".4g"), _fmt(v["ke_peak"], ".5g"),
                     _fmt(v["ke_peak_time"], ".4f"), _fmt(v["ke_end"], ".4g")])
    if not a.quiet:
        _common.print_table(prow, header=["code (end)", "packing fr.", "core fr.", "contacts/p",
                                          "mean overlap/r", "RMS displ./r", "KE peak J",
                                          "t peak s", "KE end J"])
    say()
    tol = TOLERANCES[a.scene]
    say("agreement (tolerances: " + ", ".join(f"{k} <= {v:g}" for k, v in tol.items()) + "):")
    for pair, v in phys["pairs"].items():
        ok = agree["pairs"][pair]["ok"]
        say(f"  {pair:16s} KE max {v['ke_max_over_peak']:.3g} / mean {v['ke_mean_over_peak']:.3g} "
            f"of peak; packing fraction {v['packing_fraction_abs']:.2g}; contacts/p "
            f"{v['contacts_per_particle_rel']:.2g} rel; mean overlap {v['mean_overlap_rel']:.2g} rel; "
            f"positions RMS {v['rms_position_difference_over_r']:.3g} r (max "
            f"{v['max_position_difference_over_r']:.3g} r; {v['position_difference_over_displacement']:.3g}"
            f" of the RMS displacement; RMS displacements {v['rms_displacement_rel']:.2g} rel)"
            f"  -> {'AGREE' if ok else 'DIFFER'}"
            + ("" if pair.startswith("hidem-") else "  (peers, for reference)"))

    # ------------------------------------------------------------------ JSON
    machine = _common.machine_info() if hasattr(_common, "machine_info") else {}
    result = {
        "scene": a.scene, "n": int(sc["n"]), "steps": a.steps, "dt": sc["dt"],
        "hidem_auto_dt": sc.get("hidem_auto_dt"),
        "skin": sc["skin"], "thermo_every": a.thermo_every, "repeats": a.repeats,
        "best_of": "highest Cundall number (wall clock) of the repeats; median beside",
        "codes": {c: {k: summ[c][k] for k in (
            "cundall_number", "peak_rss_bytes", "bytes_per_particle", "cundall_number_median",
            "cundall_number_cpu", "cundall_numbers", "seconds", "seconds_each",
            "loop_cpu_seconds_each", "bytes_per_particle_net", "baseline_rss_bytes",
            "reported_mbytes", "deterministic", "version", "core_built_each")}
                  for c in codes},
        "hidem_extra": {k: summ["hidem"].get(k) for k in ("critical_dt", "energy_closure",
                                                          "contacts_per_particle_start")}
        if "hidem" in codes else None,
        "ratios": ratios,
        "missing": missing,
        "physics": {"start": phys["start"], "codes": phys["codes"], "pairs": phys["pairs"]},
        "agreement": {"hidem_agrees": agree["hidem_agrees"], "tolerances": agree["tolerances"],
                      "pairs": {k: v["ok"] for k, v in agree["pairs"].items()}},
        "hidem_build": build,
        "load_average": os.getloadavg(),
        "machine": machine or {"platform": platform.platform(), "cpus": os.cpu_count()},
    }
    if a.save:
        full = dict(result)
        full["ke_history"] = {c: {k: v.tolist() for k, v in first[c]["ke_history"].items()}
                              for c in codes}
        full["runs"] = {c: summ[c] for c in codes}
        os.makedirs(os.path.dirname(os.path.abspath(a.save)), exist_ok=True)
        with open(a.save, "w") as fh:
            json.dump(full, fh, indent=1, default=str)
    _common.print_json_last(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
