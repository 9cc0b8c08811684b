"""Accuracy against run time (work-precision) and the measured stability limits.

The core offers one integration scheme, velocity Verlet (kick-drift-kick, second order
for conservative forces; the dashpots use the half-step velocity, which makes the
restitution first order in dt: hidem_integrator.f90). For each contact law ("hertz",
"linear") the time step is swept as a fraction of the critical step
(``Simulation.critical_dt``) and each run's error is set against its wall time, on four
reference problems (SI units throughout; spheres of radius 1 mm of ``MATERIAL``, a
softened "numerical sand": E = 50 MPa, nu = 0.25, rho = 2650 kg/m^3, kn = 1e4 N/m):

impact
    Two spheres meeting head-on at 1 m/s. Errors: restitution (e = 0.5 run) against the
    requested e (exact by construction of the damping, hidem_materials.f90); maximum
    force and contact duration (e = 1 run) against Hertz theory (Johnson 1985, 11.22-24)
    or the linear oscillator (Cundall & Strack 1979).
slide
    A sphere resting on a rigid plane (gravity 9.81 m/s^2, mu = 0.5), launched at
    v0 = 1 m/s without spin: it slides, then rolls. Errors: the time and the speed at
    which it starts to roll against t* = 2 v0 / (7 mu g) and v* = 5 v0 / 7.
chain
    40 touching Hertz spheres (no precompression, e = 1, frictionless), the first struck
    at 1 m/s. The speed of the solitary wave (arrival times of the velocity peak at
    particles 10..30) against Nesterenko's long-wave result (Nesterenko 2001, sec. 1.2):
    V_s = (2/sqrt 5) c xi_m^(1/4) with c^2 = 2 E / (pi rho (1 - nu^2)) and the peak strain
    xi_m = v_m / V_s (a travelling wave u(x - V t) has particle velocity V xi), so
    V_s = (4/5)^(2/5) c^(4/5) v_m^(1/5) with v_m the measured peak particle velocity.
    Hertz only: a linear chain carries no solitary wave. The long-wave theory differs
    from the discrete chain by about a percent, which is the floor of this error.
settle
    About 10^3 spheres poured at random (solid fraction 0.3) into a box, settling under
    gravity for 0.05 s. Against a reference run at 1/16 of the step dt="auto" picks
    (AUTO_DT_FRACTION / 16 of the critical step): the kinetic-energy history error
    sqrt(mean((KE - KE_ref)^2)) / max KE_ref over 100 samples, and the RMS distance of the
    final positions over the radius.

Every run reports its ledger closure error (``energies()["closure_error"]``) relative to
its energy scale (the kinetic energy put in, or the potential energy released), its wall
time (the stepping alone, without the recording observers; the least of a few repeats for
the short problems) and a status: "ok", "guard" (the divergence guard stopped it, with its
message) or "diverged" (a non-finite or ledger-breaking result the guard did not catch).

The sweep runs past 0.5 of the critical step (``check_dt=False``) until a run fails, to show
where runs actually become unstable. ``stability_thresholds`` bisects the time step of
persistent-contact scenes (dense packings, a sphere at rest) to find where the integration
becomes unstable, for docs/stability.md. ``guard_cost`` times the energy guard on and off on
the dense box of bench/cundall.py.

``hidem accuracy [--quick] [--out DIR]`` (registered with the ``hidem`` command; DIR
defaults to ./work_precision, with --quick to the current directory) and
``bench/accuracy.py`` (the repository's docs/) run it and write work_precision.csv, .md
and .png; the last line printed is one JSON object (``summary``): per problem, law and
measure the fitted convergence order and the dt at which the error crosses 1e-3.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .errors import HidemError, HidemInstabilityError
from .materials import Material
from .simulation import AUTO_DT_FRACTION, Simulation
from .walls import Plane, box

__all__ = [
    "SCHEME", "MATERIAL", "RADIUS", "FRACTIONS", "QUICK_FRACTIONS", "BEYOND", "PROBLEMS",
    "summary",
    "impact", "slide", "chain", "settle", "sweep", "stability_thresholds", "guard_cost",
    "hertz_theory", "linear_theory", "nesterenko_speed", "write_outputs", "main",
    "register_cli",
]

#: the one integration scheme of the core
SCHEME = "velocity Verlet"
#: the reference material (hidem.scenes.DENSE_MATERIAL, restitution and friction per problem)
MATERIAL = Material(young=5.0e7, poisson=0.25, density=2650.0, restitution=0.5,
                    friction=0.5, kn=1.0e4)
#: sphere radius of every problem [m]
RADIUS = 1.0e-3
#: gravity [m/s^2]
G = 9.81
#: dt / critical_dt of the full sweep (includes the dt="auto" fraction)
FRACTIONS = (0.02, 0.035, 0.05, 0.1, 0.2, 0.35, 0.5)
#: the --quick sweep
QUICK_FRACTIONS = (0.02, 0.05, 0.2, 0.5)
#: beyond the sweep, until a run fails (check_dt off)
BEYOND = (0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.3, 16.0)
#: a ledger closure beyond this fraction of the energy scale marks a run as diverged
CLOSURE_LIMIT = 0.5


def _mat(**kw) -> Material:
    d = dict(young=MATERIAL.young, poisson=MATERIAL.poisson, density=MATERIAL.density,
             restitution=MATERIAL.restitution, friction=MATERIAL.friction,
             rolling_friction=0.0, kn=MATERIAL.kn, kt_ratio=MATERIAL.kt_ratio)
    d.update(kw)
    return Material(**d)


def _mass(r: float, rho: float) -> float:
    return 4.0 / 3.0 * math.pi * r ** 3 * rho


# ---------------------------------------------------------------------------------------
# theory
# ---------------------------------------------------------------------------------------

def hertz_theory(mstar: float, rstar: float, estar: float, v: float) -> dict:
    """Elastic Hertz impact at closing speed v [m/s] (Johnson 1985, eq. 11.22-11.24):
    delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5) [m], F_max = 4/3 E* sqrt(R*)
    delta_max^(3/2) [N], t_c = 2 I delta_max / v [s] with I = sqrt(pi) Gamma(7/5) /
    Gamma(9/10) = 1.4716."""
    dmax = (15.0 * mstar * v * v / (16.0 * estar * math.sqrt(rstar))) ** 0.4
    fmax = 4.0 / 3.0 * estar * math.sqrt(rstar) * dmax ** 1.5
    integral = math.sqrt(math.pi) * math.gamma(1.4) / math.gamma(0.9)
    return {"delta_max": dmax, "force_max": fmax, "duration": 2.0 * integral * dmax / v}


def linear_theory(mstar: float, kn: float, e: float, v: float) -> dict:
    """Linear spring-dashpot impact (Cundall & Strack 1979) at closing speed v [m/s], for
    e = 1: t_c = pi / omega_0 [s], omega_0 = sqrt(kn / m*), F_max = kn v / omega_0 [N].
    (With damping the core clips the force at zero and the overlap lasts longer:
    docs/physics.md, tests/conftest.py::linear_impact.)"""
    if e != 1.0:
        raise ValueError(f"e = {e}: linear_theory is the elastic impact (e = 1)")
    w0 = math.sqrt(kn / mstar)
    return {"duration": math.pi / w0, "force_max": kn * v / w0, "delta_max": v / w0}


def nesterenko_speed(vm: float, young: float, poisson: float, density: float) -> float:
    """Solitary-wave speed [m/s] in a chain of identical Hertz spheres without
    precompression, from the peak particle velocity vm [m/s] (Nesterenko 2001, eq. 1.80
    with xi_m = vm / V_s): V_s = (4/5)^(2/5) c^(4/5) vm^(1/5), c^2 = 2 E / (pi rho (1 -
    nu^2)). It does not depend on the radius."""
    c = math.sqrt(2.0 * young / (math.pi * density * (1.0 - poisson ** 2)))
    return 0.8 ** 0.4 * c ** 0.8 * vm ** 0.2


# ---------------------------------------------------------------------------------------
# running one measured case
# ---------------------------------------------------------------------------------------

class _Failed(Exception):
    def __init__(self, status: str, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def _time_steps(build: Callable[[], Simulation], steps: int, repeats: int) -> float:
    """Least wall time [s] of ``repeats`` runs of ``steps`` steps on fresh simulations
    (no observers); the first force phase (prepare) is excluded."""
    best = float("inf")
    for _ in range(max(1, repeats)):
        sim = build()
        sim.prepare()
        try:
            best = min(best, sim.run(steps=steps, progress=False)["seconds"])
        except HidemError:
            return float("nan")
        finally:
            sim.close()
    return best


def _run(sim: Simulation, steps: int) -> dict:
    try:
        out = sim.run(steps=steps, progress=False)
    except HidemInstabilityError as e:
        raise _Failed("guard", str(e)) from None
    return out


def _closure(sim: Simulation, scale: float) -> float:
    c = sim.energies()["closure_error"]
    return abs(c) / scale if scale > 0 else float("nan")


def _check(errors: dict, closure: float) -> None:
    bad = [k for k, v in errors.items() if not math.isfinite(v)]
    if bad or not math.isfinite(closure) or closure > CLOSURE_LIMIT:
        raise _Failed("diverged", f"non-finite {bad} or ledger closure {closure:.3g} of the "
                                  f"energy scale")


# ---------------------------------------------------------------------------------------
# the problems: each takes (law, fraction) and returns one result dict
# ---------------------------------------------------------------------------------------

def _pair(law: str, mat: Material, speed: float, dt: Optional[float]) -> Simulation:
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, check_dt=False)
    k = sim.add_material(mat)
    gap = 1e-3 * RADIUS
    sim.add_particles([[-RADIUS - gap / 2, 0, 0], [RADIUS + gap / 2, 0, 0]], RADIUS,
                      material=k, velocities=[[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    return sim


def _impact_record(sim: Simulation, max_steps: int):
    rows = []
    state = {"touched": False}

    def rec(s):
        p = s.positions
        ov = 2 * RADIUS - float(np.linalg.norm(p[1] - p[0]))
        rows.append((s.time, ov, float(np.linalg.norm(s.forces[0]))))
        if ov > 0:
            state["touched"] = True
        elif state["touched"]:
            s.stop()

    rec(sim)
    sim.attach(rec, every=1)
    _run(sim, max_steps)
    a = np.array(rows)
    if not state["touched"] or a[-1, 1] > 0:
        raise _Failed("diverged", "the contact did not start and end within the run")
    return a, sim.step


def _duration(a: np.ndarray) -> float:
    t, y = a[:, 0], a[:, 1]
    pos = y > 0
    i0 = int(np.argmax(pos))
    i1 = i0 + int(np.flatnonzero(~pos[i0:])[0])

    def cut(i, j):
        return t[i] + (0.0 - y[i]) * (t[j] - t[i]) / (y[j] - y[i])

    return cut(i1 - 1, i1) - cut(i0 - 1, i0)


def impact(law: str, fraction: float, speed: float = 1.0, repeats: int = 5) -> dict:
    """Binary head-on impact of two spheres (radius RADIUS) at closing speed ``speed``
    [m/s], dt = fraction * critical_dt of the e = 0.5 scene. Errors (relative):
    restitution (e = 0.5), force_max and duration (e = 1) against theory."""
    m = _mass(RADIUS, MATERIAL.density)
    mstar, rstar = m / 2, RADIUS / 2
    estar = MATERIAL.young / (2 * (1 - MATERIAL.poisson ** 2))
    damped = _mat(restitution=0.5, friction=0.0)
    elastic = _mat(restitution=1.0, friction=0.0)
    probe = _pair(law, damped, speed, None)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    if law == "hertz":
        th = hertz_theory(mstar, rstar, estar, speed)
    else:
        th = linear_theory(mstar, MATERIAL.kn, 1.0, speed)
    budget = int(4 * (th["duration"] + 1e-3 * RADIUS / speed) / dt) + 20
    out = {"dt": dt, "dt_critical": dtc}
    steps = 0
    sims = []
    try:
        s1 = _pair(law, elastic, speed, dt)
        a1, n1 = _impact_record(s1, budget)
        s2 = _pair(law, damped, speed, dt)
        a2, n2 = _impact_record(s2, budget)
        sims = [s1, s2]
        v = s2.velocities
        e_num = float(v[1, 0] - v[0, 0]) / speed
        errors = {
            "restitution": abs(e_num - 0.5) / 0.5,
            "force_max": abs(float(a1[:, 2].max()) - th["force_max"]) / th["force_max"],
            "duration": abs(_duration(a1) - th["duration"]) / th["duration"],
        }
        ke0 = 0.5 * mstar * speed ** 2
        closure = max(_closure(s1, ke0), _closure(s2, ke0))
        steps = n1 + n2
        _check(errors, closure)
    except _Failed as f:
        return {**out, "steps": steps, "seconds": float("nan"), "errors": {},
                "closure": float("nan"), "status": f.status, "message": f.message}
    finally:
        for s in sims:
            s.close()
    seconds = (_time_steps(lambda: _pair(law, elastic, speed, dt), n1, repeats)
               + _time_steps(lambda: _pair(law, damped, speed, dt), n2, repeats))
    return {**out, "steps": steps, "seconds": seconds, "errors": errors, "closure": closure,
            "status": "ok", "message": "", "restitution_measured": e_num}


def _slider(law: str, v0: float, dt: Optional[float]) -> Simulation:
    mat = _mat(restitution=0.5, friction=0.5)
    m = _mass(RADIUS, mat.density)
    if law == "hertz":
        es = mat.young / (1 - mat.poisson ** 2)
        d = (m * G / (4.0 / 3.0 * es * math.sqrt(RADIUS))) ** (2.0 / 3.0)
    else:
        d = m * G / mat.kn
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, gravity=(0, 0, -G),
                     check_dt=False)
    k = sim.add_material(mat)
    sim.add_wall(Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, RADIUS - d]], RADIUS, material=k, velocities=[[v0, 0, 0]])
    return sim


def slide(law: str, fraction: float, v0: float = 1.0, repeats: int = 3) -> dict:
    """A sphere sliding on a plane (mu = 0.5) until it rolls; errors (relative) of the
    time and speed of the onset of rolling against t* = 2 v0 / (7 mu g), v* = 5 v0 / 7.

    The slip speed v_x - r w_y falls linearly while the sphere slides; the onset is where
    the straight line through the samples with slip in (0.1, 0.9) v0 reaches zero, and
    the speed there is the straight line through v_x on the same samples."""
    mu = 0.5
    t_th = 2 * v0 / (7 * mu * G)
    v_th = 5 * v0 / 7
    probe = _slider(law, v0, None)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    steps = int(math.ceil(1.3 * t_th / dt))
    every = max(1, steps // 1500)
    out = {"dt": dt, "dt_critical": dtc}
    sim = _slider(law, v0, dt)
    rows = []

    def rec(s):
        v, w = s.velocities[0], s.angular_velocities[0]
        rows.append((s.time, v[0], v[0] - RADIUS * w[1]))

    rec(sim)
    sim.attach(rec, every=every)
    try:
        _run(sim, steps)
        a = np.array(rows)
        sel = (a[:, 2] > 0.1 * v0) & (a[:, 2] < 0.9 * v0)
        if sel.sum() < 3:
            raise _Failed("diverged", "too few sliding samples")
        ps = np.polyfit(a[sel, 0], a[sel, 2], 1)
        pv = np.polyfit(a[sel, 0], a[sel, 1], 1)
        t_on = -ps[1] / ps[0]
        v_on = float(np.polyval(pv, t_on))
        errors = {"roll_time": abs(t_on - t_th) / t_th, "roll_speed": abs(v_on - v_th) / v_th}
        closure = _closure(sim, 0.5 * sim.masses[0] * v0 ** 2)
        _check(errors, closure)
    except _Failed as f:
        return {**out, "steps": sim.step, "seconds": float("nan"), "errors": {},
                "closure": float("nan"), "status": f.status, "message": f.message}
    finally:
        sim.close()
    seconds = _time_steps(lambda: _slider(law, v0, dt), steps, repeats)
    return {**out, "steps": steps, "seconds": seconds, "errors": errors, "closure": closure,
            "status": "ok", "message": ""}


CHAIN_N = 40
CHAIN_SPAN = (10, 30)


def _chain(law: str, v0: float, dt: Optional[float]) -> Simulation:
    mat = _mat(restitution=1.0, friction=0.0)
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, check_dt=False)
    k = sim.add_material(mat)
    x = 2 * RADIUS * np.arange(CHAIN_N)
    pos = np.column_stack([x, np.zeros(CHAIN_N), np.zeros(CHAIN_N)])
    vel = np.zeros((CHAIN_N, 3))
    vel[0, 0] = v0
    sim.add_particles(pos, RADIUS, material=k, velocities=vel)
    return sim


def chain(law: str, fraction: float, v0: float = 1.0, repeats: int = 3) -> dict:
    """Solitary wave in a chain of CHAIN_N touching Hertz spheres, the first struck at v0
    [m/s]. Error (relative) of the wave speed measured between particles CHAIN_SPAN
    against ``nesterenko_speed`` of the measured peak particle velocity."""
    if law != "hertz":
        raise ValueError("the chain problem is for the Hertz law only (a linear chain "
                         "carries no solitary wave)")
    probe = _chain(law, v0, None)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    v_est = nesterenko_speed(0.5 * v0, MATERIAL.young, MATERIAL.poisson, MATERIAL.density)
    steps = int(math.ceil(1.6 * 2 * RADIUS * CHAIN_N / v_est / dt))
    out = {"dt": dt, "dt_critical": dtc}
    sim = _chain(law, v0, dt)
    rows = []
    sim.attach(lambda s: rows.append(s.velocities[:, 0]), every=1)
    try:
        _run(sim, steps)
        v = np.array(rows)            # (steps, n)
        t = dt * np.arange(1, len(v) + 1)
        lo, hi = CHAIN_SPAN
        tp, vp = [], []
        for i in range(lo, hi + 1):
            k = int(np.argmax(v[:, i]))
            if k == 0 or k == len(v) - 1:
                raise _Failed("diverged", f"no velocity peak at particle {i}")
            y0, y1, y2 = v[k - 1, i], v[k, i], v[k + 1, i]
            den = y0 - 2 * y1 + y2
            s = 0.5 * (y0 - y2) / den if den != 0 else 0.0
            tp.append(t[k] + s * dt)
            vp.append(y1 - 0.25 * (y0 - y2) * s)
        xs = 2 * RADIUS * np.arange(lo, hi + 1)
        speed = float(np.polyfit(tp, xs, 1)[0])
        vm = float(np.mean(vp))
        vs = nesterenko_speed(vm, MATERIAL.young, MATERIAL.poisson, MATERIAL.density)
        errors = {"wave_speed": abs(speed - vs) / vs}
        closure = _closure(sim, 0.5 * sim.masses[0] * v0 ** 2)
        _check(errors, closure)
    except _Failed as f:
        return {**out, "steps": sim.step, "seconds": float("nan"), "errors": {},
                "closure": float("nan"), "status": f.status, "message": f.message}
    finally:
        sim.close()
    seconds = _time_steps(lambda: _chain(law, v0, dt), steps, repeats)
    return {**out, "steps": steps, "seconds": seconds, "errors": errors, "closure": closure,
            "status": "ok", "message": "", "wave_speed": speed, "theory_speed": vs,
            "peak_velocity": vm}


SETTLE_TIME = 0.05
SETTLE_SAMPLES = 100


def _settle_scene(law: str, n: int, dt: Optional[float], seed: int = 7) -> Simulation:
    from .packing import random_box  # noqa: PLC0415
    v1 = _mass(RADIUS, 1.0)
    side = (n * v1 / 0.6) ** (1.0 / 3.0)
    h0 = n * v1 / (0.3 * side * side)
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, gravity=(0, 0, -G),
                     check_dt=False)
    k = sim.add_material(_mat(restitution=0.5, friction=0.5))
    sim.add_walls(box((0, 0, 0), (side, side, 1.5 * h0)))
    pos, r = random_box(n, RADIUS, (0, 0, 0), (side, side, h0), rng=seed,
                        max_fraction=0.31)
    sim.add_particles(pos, r, material=k)
    return sim


def _settle_run(law: str, n: int, dt: float):
    sim = _settle_scene(law, n, dt)
    mass = sim.masses
    rows = []

    def rec(s):
        v = s.velocities
        rows.append((s.time, 0.5 * float(np.einsum("i,ij,ij->", mass, v, v))))

    rec(sim)
    sim.attach(rec, interval=SETTLE_TIME / SETTLE_SAMPLES)
    pe0 = sim.energies()["potential"]
    steps = int(round(SETTLE_TIME / dt))
    try:
        out = _run(sim, steps)
        pe = sim.energies()["potential"]
        closure = _closure(sim, abs(pe0 - pe))
        pos = sim.positions
    finally:
        sim.close()
    return np.array(rows), pos, closure, out["seconds"], steps


_SETTLE_REF: dict = {}


def settle(law: str, fraction: float, n: int = 1000) -> dict:
    """n spheres settling in a box for SETTLE_TIME; errors against a run at
    AUTO_DT_FRACTION / 16 of the critical step: ke_history = sqrt(mean((KE - KE_ref)^2))
    / max KE_ref on the sample times, positions = RMS |x - x_ref| / RADIUS at the end."""
    probe = _settle_scene(law, n, None)
    dtc = probe.critical_dt
    probe.close()
    key = (law, n)
    if key not in _SETTLE_REF:
        _SETTLE_REF[key] = _settle_run(law, n, AUTO_DT_FRACTION / 16 * dtc)
    ref_ke, ref_pos, _, _, _ = _SETTLE_REF[key]
    dt = fraction * dtc
    out = {"dt": dt, "dt_critical": dtc}
    try:
        ke, pos, closure, seconds, steps = _settle_run(law, n, dt)
        kr = np.interp(ke[:, 0], ref_ke[:, 0], ref_ke[:, 1])
        errors = {
            "ke_history": float(np.sqrt(np.mean((ke[:, 1] - kr) ** 2)) / ref_ke[:, 1].max()),
            "positions": float(np.sqrt(np.mean(np.sum((pos - ref_pos) ** 2, axis=1)))
                               / RADIUS),
        }
        _check(errors, closure)
    except _Failed as f:
        return {**out, "steps": 0, "seconds": float("nan"), "errors": {},
                "closure": float("nan"), "status": f.status, "message": f.message}
    return {**out, "steps": steps, "seconds": seconds, "errors": errors, "closure": closure,
            "status": "ok", "message": ""}


#: problem name -> (function, laws, primary measure)
PROBLEMS = {
    "impact": (impact, ("hertz", "linear"), "force_max"),
    "slide": (slide, ("hertz", "linear"), "roll_time"),
    "chain": (chain, ("hertz",), "wave_speed"),
    "settle": (settle, ("hertz", "linear"), "ke_history"),
}


# ---------------------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------------------

def sweep(problems=tuple(PROBLEMS), laws=("hertz", "linear"), fractions=FRACTIONS,
          beyond=BEYOND, settle_n: int = 1000, log=None) -> list:
    """Run every problem for every law at dt = fraction * critical_dt, then at the
    ``beyond`` fractions until the first run that fails. Returns a list of result dicts
    (problem, law, scheme, fraction, dt [s], dt_critical [s], steps, seconds [s], errors
    {measure: relative error}, closure (relative), status, message)."""
    rows = []
    for name in problems:
        fn, plaws, _ = PROBLEMS[name]
        for law in laws:
            if law not in plaws:
                continue
            for k, f in enumerate(tuple(fractions) + tuple(beyond)):
                if k >= len(fractions) and rows and rows[-1]["status"] != "ok":
                    break
                kw = {"n": settle_n} if name == "settle" else {}
                t0 = time.perf_counter()
                r = fn(law, f, **kw)
                r.update(problem=name, law=law, scheme=SCHEME, fraction=f)
                rows.append(r)
                if log:
                    errs = ", ".join(f"{m} {e:.3g}" for m, e in r["errors"].items())
                    print(f"{name:7s} {law:6s} dt = {f:6.3f} dtc  {r['status']:8s} "
                          f"{r['seconds']:.3g} s  {errs}  closure {r['closure']:.2g}  "
                          f"[{time.perf_counter() - t0:.1f} s]", file=log, flush=True)
    return rows


# ---------------------------------------------------------------------------------------
# stability thresholds (persistent contacts) and the guard cost
# ---------------------------------------------------------------------------------------

def _bisect(stable: Callable[[float], bool], lo: float, hi: float, steps: int = 7):
    """(lo, hi): the largest fraction found stable and the smallest found unstable
    (geometric bisection); hi is None when even ``hi`` is stable."""
    if not stable(lo):
        return (None, lo)
    if stable(hi):
        return (hi, None)
    for _ in range(steps):
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return (lo, hi)


def _persistent_stable(build: Callable[[], Simulation], fraction: float, steps: int,
                       tol: float = 1e-2) -> bool:
    """A run of ``steps`` at dt = fraction * critical_dt (the estimate of the initial
    state, contacts included) is stable when the guard does not stop it and its ledger
    creates no more than ``tol`` of the energy scale (closure error; the scale is the elastic
    energy at the start plus the potential energy released plus the largest kinetic
    energy): an unstable integration creates energy, which either grows without bound or
    is burnt by the sliders (closure > 0)."""
    sim = build()
    sim.set_guard(check_dt=False)
    sim.dt = fraction * sim.critical_dt
    try:
        sim.prepare()
        e0 = sim.energies()
        kmax = [0.0]
        sim.attach(lambda s: kmax.__setitem__(0, max(kmax[0], s.energies()["kinetic"])),
                   every=max(1, steps // 20))
        try:
            sim.run(steps=steps, progress=False)
        except HidemInstabilityError:
            return False
        e = sim.energies()
        scale = e0["elastic"] + abs(e0["potential"] - e["potential"]) + kmax[0] \
            + e0["kinetic"]
        # energy created (closure > 0) marks the instability; a stable run loses a little
        # to the first-order booking of the dashpots and sliders (closure < 0)
        return bool(np.isfinite(e["closure_error"]) and e["closure_error"] < tol * scale)
    finally:
        sim.close()


def _copy_scene(src: Simulation, law: str, mat: Material, walls=True) -> Callable:
    pos, rad = src.positions, src.radii
    wl = list(src.walls) if walls else []
    g = src.gravity

    def build():
        sim = Simulation(law=law, dt=1.0, gravity=g, initial_overlap=0.2)
        k = sim.add_material(mat)
        for w in wl:
            sim.add_wall(w)
        sim.add_particles(pos, rad, material=k)
        return sim
    return build


def stability_thresholds(quick: bool = False, log=None) -> list:
    """Bisect dt / critical_dt where persistent-contact scenes become unstable. Returns a
    list of dicts: scene, law, restitution, friction, lo (stable), hi (unstable), as
    fractions of the estimate of that scene."""
    from . import scenes  # noqa: PLC0415
    out = []
    steps = 1500 if quick else 3000
    n_box = 500

    def record(scene, law, e, mu, res, note=""):
        d = {"scene": scene, "law": law, "restitution": e, "friction": mu,
             "lo": res[0], "hi": res[1], "note": note}
        out.append(d)
        if log:
            print(f"threshold {scene:24s} {law:6s} e {e:4.2f} mu {mu:4.2f}: stable "
                  f"{res[0]}, unstable {res[1]} (x estimate) {note}", file=log, flush=True)

    # a dense packing settled under gravity (the scene of bench/cundall.py, 500 spheres)
    cases = [(0.5, 0.5), (1.0, 0.5), (0.1, 0.5)] if quick else \
        [(0.5, 0.5), (1.0, 0.5), (0.9, 0.5), (0.1, 0.5), (0.5, 0.0)]
    for law in ("hertz", "linear"):
        boxes = {}
        for e, mu in cases:
            if mu not in boxes:
                boxes[mu] = scenes.dense_box(n_box, law=law, friction=mu)
            mat = Material(young=scenes.DENSE_MATERIAL.young,
                           poisson=scenes.DENSE_MATERIAL.poisson,
                           density=scenes.DENSE_MATERIAL.density, restitution=e,
                           friction=mu, kn=scenes.DENSE_MATERIAL.kn)
            build = _copy_scene(boxes[mu], law, mat)
            record("dense box (500)", law, e, mu,
                   _bisect(lambda f: _persistent_stable(build, f, steps), 0.1, 16.0),
                   note="" if mu > 0 else "frictionless: the pile creeps, collisions "
                        "bias the dashpot ledger (check the kinetic energy)")
        for b in boxes.values():
            b.close()
    # a sphere at rest on a plane (one wall contact); with rolling friction
    for law in ("hertz", "linear"):
        for e, mu, mur in ((1.0, 0.5, 0.0), (0.5, 0.5, 0.0), (0.5, 0.5, 0.5)):
            mat = _mat(restitution=e, friction=mu, rolling_friction=mur)

            def at_rest(law=law, mat=mat):
                m = _mass(RADIUS, mat.density)
                if law == "hertz":
                    es = mat.young / (1 - mat.poisson ** 2)
                    d = (m * G / (4.0 / 3.0 * es * math.sqrt(RADIUS))) ** (2.0 / 3.0)
                else:
                    d = m * G / mat.kn
                s = Simulation(law=law, dt=1.0, gravity=(0, 0, -G))
                k = s.add_material(mat)
                s.add_wall(Plane((0, 0, 0), (0, 0, 1)))
                s.add_particles([[0, 0, RADIUS - d]], RADIUS, material=k,
                                velocities=[[1e-4, 0, 0]])
                return s
            record("sphere at rest on a plane", law, e, mu,
                   _bisect(lambda f: _persistent_stable(at_rest, f, steps), 0.1, 16.0),
                   note=f"mu_r = {mur}" if mur else "")
    return out


def guard_cost(n: int = 10000, steps: Optional[int] = None, repeats: int = 5,
               log=None) -> dict:
    """Wall time of the dense box of bench/cundall.py (hidem.scenes.dense_box(n), Hertz,
    mu = 0.5) with the energy guard on and off, alternating, ``repeats`` runs each.
    Returns seconds_on, seconds_off (medians), cost = on / off - 1. The overlap and
    non-finite checks are always on (they are part of the force and kick loops)."""
    from . import scenes  # noqa: PLC0415
    sim = scenes.dense_box(n)
    sim.prepare()
    if steps is None:
        t0 = time.perf_counter()
        sim.run(steps=20, progress=False)
        per = (time.perf_counter() - t0) / 20
        steps = max(50, int(2.0 / per))
    on, off = [], []
    for _ in range(repeats):
        for flag, acc in ((True, on), (False, off)):
            sim.set_guard(energy_guard=flag)
            acc.append(sim.run(steps=steps, progress=False)["seconds"])
    sim.close()
    res = {"n": n, "steps": steps, "seconds_on": float(np.median(on)),
           "seconds_off": float(np.median(off))}
    res["cost"] = res["seconds_on"] / res["seconds_off"] - 1.0
    if log:
        print(f"guard cost: n = {n}, {steps} steps x {repeats}: on {res['seconds_on']:.3f} s, "
              f"off {res['seconds_off']:.3f} s, cost {100 * res['cost']:+.2f} %", file=log,
              flush=True)
    return res


# ---------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------

_CSV_FIELDS = ("problem", "law", "scheme", "fraction", "dt", "dt_critical", "steps",
               "seconds", "measure", "error", "closure", "status", "message")


def _flat(rows: list) -> list:
    out = []
    for r in rows:
        base = {k: r.get(k, "") for k in _CSV_FIELDS if k not in ("measure", "error")}
        if r["status"] == "ok":
            for m, e in r["errors"].items():
                out.append({**base, "measure": m, "error": e})
        else:
            out.append({**base, "measure": "", "error": float("nan")})
    return out


def _first_failure(rows: list, problem: str, law: str):
    ok = [r["fraction"] for r in rows if r["problem"] == problem and r["law"] == law
          and r["status"] == "ok"]
    bad = [r for r in rows if r["problem"] == problem and r["law"] == law
           and r["status"] != "ok"]
    return (max(ok) if ok else None), (bad[0] if bad else None)


def write_outputs(rows: list, out_dir, thresholds: Optional[list] = None,
                  guard: Optional[dict] = None, quick: bool = False,
                  seconds: Optional[float] = None) -> dict:
    """Write work_precision.csv, .md and .png into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"work_precision.{k}" for k in ("csv", "md", "png")}
    flat = _flat(rows)
    for t in thresholds or ():
        flat.append({"problem": f"threshold: {t['scene']}", "law": t["law"],
                     "scheme": SCHEME, "fraction": t["lo"], "dt": "", "dt_critical": "",
                     "steps": "", "seconds": "", "measure": "stable_up_to",
                     "error": t["hi"], "closure": "",
                     "status": f"e={t['restitution']} mu={t['friction']} {t['note']}".strip(),
                     "message": "fraction = largest stable dt / estimate, error column = "
                                "smallest unstable"})
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_CSV_FIELDS)
        w.writeheader()
        for r in flat:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    paths["md"].write_text(_markdown(rows, thresholds, guard, quick, seconds))
    _plot(rows, thresholds, paths["png"])
    return paths


def _fmt(x, spec=".2e"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _markdown(rows, thresholds, guard, quick, seconds) -> str:
    L = ["# Work-precision of hidem: error against run time", "",
         f"Generated by `bench/accuracy.py{' --quick' if quick else ''}` "
         f"(= `hidem accuracy`){'' if seconds is None else f' in {seconds:.0f} s'}. "
         f"Scheme: **{SCHEME}** (the only integrator of the core, hidem_integrator.f90). "
         f"Spheres of radius {RADIUS * 1e3:g} mm, E = {MATERIAL.young:.3g} Pa, nu = "
         f"{MATERIAL.poisson}, rho = {MATERIAL.density:g} kg/m^3, kn = {MATERIAL.kn:g} N/m "
         f"(linear law). dt is given as a fraction of `critical_dt` of each scene; "
         f"dt=\"auto\" is {AUTO_DT_FRACTION}. Errors are relative; closure is the energy "
         f"ledger's closure error over the energy scale of the run; seconds is the wall "
         f"time of the stepping alone (one core). See docs/stability.md for the critical "
         f"step and the measured stability limits.", ""]
    for name, (_, plaws, _) in PROBLEMS.items():
        sub = [r for r in rows if r["problem"] == name]
        if not sub:
            continue
        measures = []
        for r in sub:
            for m in r["errors"]:
                if m not in measures:
                    measures.append(m)
        L += [f"## {name}", "", (PROBLEMS_DOC.get(name, "")), ""]
        head = "| law | dt/dtc | dt [s] | steps | seconds | " + \
            " | ".join(measures) + " | closure | status |"
        L += [head, "|" + "---|" * (head.count("|") - 1)]
        for r in sub:
            errs = " | ".join(_fmt(r["errors"].get(m)) for m in measures)
            st = r["status"] if r["status"] == "ok" else \
                f"{r['status']}: {r['message'][:90]}"
            mark = " (auto)" if abs(r["fraction"] - AUTO_DT_FRACTION) < 1e-12 else ""
            L.append(f"| {r['law']} | {r['fraction']:g}{mark} | {_fmt(r['dt'], '.3e')} | "
                     f"{r['steps']} | {_fmt(r['seconds'], '.3g')} | {errs} | "
                     f"{_fmt(r['closure'], '.1e')} | {st} |")
        L.append("")
        for law in plaws:
            ok, bad = _first_failure(rows, name, law)
            if bad is not None:
                L.append(f"- {law}: runs fine up to dt = {ok:g} of the estimate; at "
                         f"{bad['fraction']:g} it {bad['status']}: {bad['message'][:160]}")
            elif ok is not None:
                L.append(f"- {law}: no failure up to dt = {ok:g} of the estimate")
        L.append("")
    if thresholds:
        L += ["## Stability limits of persistent contacts (bisection on dt)", "",
              "dt / critical_dt of the scene at which the run is still stable (lo) and is "
              "not (hi): the guard stopped it, or its ledger stopped closing (energy "
              "created by the integration). Estimate = 1.", "",
              "| scene | law | e | mu | stable up to | unstable at | note |",
              "|---|---|---|---|---|---|---|"]
        for t in thresholds:
            L.append(f"| {t['scene']} | {t['law']} | {t['restitution']} | {t['friction']} | "
                     f"{_fmt(t['lo'], '.3g')} | {_fmt(t['hi'], '.3g')} | {t['note']} |")
        L.append("")
    if guard:
        L += ["## Cost of the energy guard", "",
              f"hidem.scenes.dense_box({guard['n']}) (the scene of bench/cundall.py), "
              f"{guard['steps']} steps per run, median of alternating runs: guard on "
              f"{guard['seconds_on']:.3f} s, off {guard['seconds_off']:.3f} s: "
              f"**{100 * guard['cost']:+.1f} %**. (The energy sums it compares are fused "
              f"into the second half kick and computed either way.)", ""]
    return "\n".join(L) + "\n"


PROBLEMS_DOC = {
    "impact": "Two spheres head-on at 1 m/s. restitution: e = 0.5 run against e; "
              "force_max, duration: e = 1 run against Hertz theory (Johnson 1985) or the "
              "linear oscillator.",
    "slide": "A sphere launched at 1 m/s on a plane (mu = 0.5): time and speed of the onset "
             "of rolling against t* = 2 v0 / (7 mu g), v* = 5 v0 / 7.",
    "chain": "40 touching Hertz spheres, the first struck at 1 m/s: solitary-wave speed "
             "against Nesterenko's V_s = (4/5)^(2/5) c^(4/5) v_m^(1/5), c^2 = 2E / (pi rho "
             "(1 - nu^2)) (Hertz only; the long-wave theory is the floor of this error).",
    "settle": "About 10^3 spheres settling in a box for 0.05 s, against a run at 1/16 of "
              "the dt=\"auto\" step: ke_history = RMS(KE - KE_ref) / max KE_ref, positions "
              "= RMS |x - x_ref| / radius at the end (the packing is chaotic: positions "
              "decorrelate once the grains collide many times).",
}


def _plot(rows, thresholds, path) -> None:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    styles = {"hertz": "-", "linear": "--"}
    markers = ["o", "s", "^", "D", "v"]
    for ax, name in zip(axes.flat[:4], PROBLEMS):
        sub = [r for r in rows if r["problem"] == name and r["status"] == "ok"]
        measures = []
        for r in sub:
            for m in r["errors"]:
                if m not in measures:
                    measures.append(m)
        for law in ("hertz", "linear"):
            for mi, m in enumerate(measures):
                pts = [(r["seconds"], r["errors"][m], r["fraction"]) for r in sub
                       if r["law"] == law and m in r["errors"]
                       and r["errors"][m] > 0 and r["seconds"] > 0]
                if not pts:
                    continue
                x, y, f = map(np.array, zip(*pts))
                ax.loglog(x, y, styles[law] + markers[mi % 5], ms=4,
                          label=f"{law}: {m}")
                a = np.flatnonzero(np.abs(f - AUTO_DT_FRACTION) < 1e-12)
                if len(a):
                    ax.loglog(x[a], y[a], "*", ms=14, mfc="none", mec="k")
        ax.set_title(f"{name} ({SCHEME})")
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("relative error")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no error to plot", transform=ax.transAxes, ha="center")
    # error against dt / dtc, with failures
    ax = axes.flat[4]
    for k, (name, (_, plaws, prim)) in enumerate(PROBLEMS.items()):
        for law in plaws:
            sub = [r for r in rows if r["problem"] == name and r["law"] == law]
            pts = [(r["fraction"], r["errors"][prim]) for r in sub
                   if r["status"] == "ok" and r["errors"].get(prim, 0) > 0]
            if not pts:
                continue
            f, y = map(np.array, zip(*pts))
            line, = ax.loglog(f, y, styles[law] + markers[k % 5], ms=4,
                              label=f"{name} {law}: {prim}")
            _, bad = _first_failure(rows, name, law)
            if bad is not None:
                ax.loglog([bad["fraction"]], [y.max()], "x", ms=12, mew=2,
                          color=line.get_color())
    ax.axvline(AUTO_DT_FRACTION, color="k", ls=":", lw=1)
    ax.axvline(1.0, color="r", ls="-", lw=1)
    ax.text(AUTO_DT_FRACTION, ax.get_ylim()[1], ' dt="auto"', va="top", fontsize=8)
    ax.text(1.0, ax.get_ylim()[1], " estimate", va="top", fontsize=8, color="r")
    ax.set_xlabel("dt / critical_dt  (x: first failed run)")
    ax.set_ylabel("relative error (primary measure)")
    ax.set_title("error against the step; where runs fail")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)
    # measured stability limits of persistent contacts
    ax = axes.flat[5]
    if thresholds:
        labels = []
        for i, t in enumerate(thresholds):
            short = "dense box" if t["scene"].startswith("dense") else "sphere on plane"
            lab = f"{short}, {t['law']}, e={t['restitution']}, mu={t['friction']}" \
                + (f", {t['note']}" if t["note"] else "")
            labels.append(lab)
            lo = t["lo"] if t["lo"] is not None else 0.1
            hi = t["hi"] if t["hi"] is not None else 16.0
            ax.plot([lo, hi], [i, i], "-", color="C3", lw=3)
            ax.plot([lo], [i], "|", color="k", ms=10)
        ax.set_yticks(range(len(labels)))
        ax.set_yticklabels(labels, fontsize=6)
        ax.set_xscale("log")
        ax.set_xlim(0.15, 20.0)
        ax.set_xticks([0.2, 0.5, 1, 2, 5, 10])
        ax.set_xticklabels(["0.2", "0.5", "1", "2", "5", "10"])
        ax.minorticks_off()
        ax.axvline(1.0, color="r", lw=1)
        ax.axvline(AUTO_DT_FRACTION, color="k", ls=":", lw=1)
        ax.set_xlabel("dt / critical_dt where instability starts (bisection)")
        ax.set_title("measured instability vs the estimate (= 1)")
        ax.grid(True, which="both", axis="x", alpha=0.3)
    else:
        ax.axis("off")
    fig.suptitle("hidem work-precision (one core); star: dt=\"auto\"", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------

def summary(rows: list, level: float = 1e-3) -> dict:
    """Per problem, law and measure of a sweep (``sweep``): the convergence order, the
    least-squares slope of log(error) against log(dt) over the runs that succeeded at
    steps up to the critical one, and the step [s] (and fraction of the critical step)
    at which the error crosses ``level``, interpolated log-log between the two runs
    around it (None when no run crosses it; the first crossing from below as dt grows).
    Errors of exactly 0 are left out of the fit. Returns {"scheme", "level",
    "problems": {problem: {law: {measure: {"order", "dt_at_level",
    "fraction_at_level", "points"}}}}}."""
    out: dict = {}
    groups: dict = {}
    for r in rows:
        if r.get("status") != "ok" or r["fraction"] > 1.0:
            continue
        for m, err in r["errors"].items():
            groups.setdefault((r["problem"], r["law"], m), []).append(
                (r["fraction"], r["dt"], err))
    for (prob, law, m), pts in groups.items():
        pts.sort()
        fit = [(math.log(dt), math.log(err)) for _, dt, err in pts
               if err > 0 and math.isfinite(err)]
        order = None
        if len(fit) >= 2:
            xm = sum(x for x, _ in fit) / len(fit)
            ym = sum(y for _, y in fit) / len(fit)
            sxx = sum((x - xm) ** 2 for x, _ in fit)
            if sxx > 0:
                order = sum((x - xm) * (y - ym) for x, y in fit) / sxx
        dt_at = frac_at = None
        for (f0, d0, e0), (f1, d1, e1) in zip(pts, pts[1:]):
            if e0 < level <= e1 and e0 > 0:
                w = math.log(level / e0) / math.log(e1 / e0)
                dt_at = math.exp(math.log(d0) + w * math.log(d1 / d0))
                frac_at = math.exp(math.log(f0) + w * math.log(f1 / f0))
                break
        out.setdefault(prob, {}).setdefault(law, {})[m] = {
            "order": order, "dt_at_level": dt_at, "fraction_at_level": frac_at,
            "points": len(pts)}
    return {"scheme": SCHEME, "level": level, "problems": out}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="reduced sweep (4 steps, 300 settling spheres, short bisections), "
                        "written into the current directory unless --out says otherwise")
    p.add_argument("--out", default=None,
                   help="folder for work_precision.* (default ./work_precision; with "
                        "--quick the current directory; bench/accuracy.py writes the "
                        "repository's docs/)")
    p.add_argument("--problems", nargs="+", choices=list(PROBLEMS), default=list(PROBLEMS))
    p.add_argument("--laws", nargs="+", choices=["hertz", "linear"],
                   default=["hertz", "linear"])
    p.add_argument("--no-thresholds", action="store_true",
                   help="skip the bisection of the stability limits")
    p.add_argument("--guard-cost", type=int, default=None, metavar="N",
                   help="also time the energy guard on dense_box(N) (e.g. 10000)")


def output_folder(args) -> Path:
    """Where the report goes: ``--out``, else the current directory with ``--quick``,
    else ./work_precision."""
    if args.out is not None:
        return Path(args.out)
    return Path(".") if args.quick else Path("work_precision")


def run_cli(args) -> int:
    t0 = time.perf_counter()
    log = sys.stderr
    print(f"hidem accuracy: scheme {SCHEME}; laws {args.laws}; problems {args.problems}",
          file=log)
    rows = sweep(args.problems, args.laws,
                 QUICK_FRACTIONS if args.quick else FRACTIONS,
                 BEYOND[1::2] if args.quick else BEYOND,
                 settle_n=300 if args.quick else 1000, log=log)
    thr = None if args.no_thresholds else stability_thresholds(args.quick, log=log)
    guard = None if args.guard_cost is None else guard_cost(args.guard_cost, log=log)
    out = output_folder(args)
    paths = write_outputs(rows, out, thr, guard, args.quick, time.perf_counter() - t0)
    print("hidem accuracy: wrote " + ", ".join(str(p) for p in paths.values()))
    # the last line: one JSON object, the fitted order and the dt at 1e-3 per measure
    print(json.dumps(summary(rows)), flush=True)
    return 0


def register_cli(register) -> None:
    """Register ``hidem accuracy`` (hidem/cli.py loads this lazily)."""
    register("accuracy", add_arguments, run_cli,
             "work-precision sweep and stability limits -> ./work_precision/")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="accuracy", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
