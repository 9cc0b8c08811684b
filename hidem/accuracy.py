"""Accuracy against run time (work-precision), per integration scheme, and the measured
stability limits: the report a user picks the scheme and the time step from.

Schemes (``Simulation.integrator``, docs/integrators.md): velocity Verlet (second order)
and symplectic Euler (first order). For each contact law ("hertz", "linear") and scheme
the time step is swept as a fraction of the critical step (``Simulation.critical_dt``).
SI units throughout; spheres of radius 1 mm of ``MATERIAL``, a softened "numerical
sand": E = 50 MPa, nu = 0.25, rho = 2650 kg/m^3, kn = 1e4 N/m.

**Errors are time-step errors.** Each deterministic problem's reference is the converged
discrete solution of the same model and scheme: a run at ``min(fractions) / REF_DIVISOR``
of the critical step, whose own error is estimated by the run at twice that step (the
difference of the two, an upper bound of the finer one's error for any order >= 1). The
error of a run is |q(dt) - q_ref| / |q_ref|; the gap between the reference and theory
(the model's error, not the step's) is given separately:

impact
    Two spheres meeting head-on at 1 m/s. restitution (e = 0.5 run; theory: the e
    asked), force_max and duration (e = 1 run; theory: Hertz, Johnson 1985, 11.22-24, or
    the linear oscillator, Cundall & Strack 1979).
slide
    A sphere resting on a rigid plane (g = 9.81 m/s^2, mu = 0.5), launched at v0 = 0.1
    m/s without spin: it slides, then rolls. roll_time and roll_speed, the onset of rolling
    (theory: t* = 2 v0 / (7 mu g), v* = 5 v0 / 7).
chain
    40 touching Hertz spheres (no precompression, e = 1, frictionless), the first struck
    at 1 m/s: wave_speed, the speed of the solitary wave between particles 10..30
    (theory: Nesterenko 2001, sec. 1.2, V_s = (4/5)^(2/5) c^(4/5) v_m^(1/5), c^2 = 2 E /
    (pi rho (1 - nu^2)), v_m the measured peak particle velocity). Hertz only.

**Many-body scenes are measured by statistics.** settle: ``SETTLE_N`` spheres poured at
random (solid fraction 0.3) into a box settle for ``SETTLE_TIME`` under gravity
(mu = 0.5, e = 0.5), for ``SEEDS`` pours: packing_fraction (solid fraction of the lower
half of the bed, spherical caps cut exactly), coordination (pair contacts per sphere),
ke_decay_time (from the kinetic-energy peak to 1e-2 of it) and wall_pressure (normal
force on the floor over its area [Pa]). Trajectories of a packing are chaotic, so the
dt-error is that of the ensemble mean against the mean at the smallest step, set against
the seed-to-seed spread (sample standard deviation over the seeds, relative); the dt at
which the dt-error rises above the spread is reported.

**The x-axis is the run time that dt costs on a real scene**: ``measure_cost`` times
steps of hidem.scenes.dense_box(10^5) (bench/cundall.py's packing, the same material) on
one core with each scheme; a run at dt = f critical_dt then costs step_seconds / (f
dtc_packing) wall seconds per simulated second of that packing (``run_seconds``). It is
the cost of the step fraction f on the 10^5 packing, measured once and scaled by 1/dt.

Every run reports its ledger closure error relative to its energy scale and a status:
"ok", "guard" (the divergence guard stopped it, message kept) or "diverged" (a
non-finite or ledger-breaking result the guard did not catch). The sweep runs past the
critical step (``check_dt=False``) until a run fails. ``stability_thresholds`` bisects
the step of persistent-contact scenes (velocity Verlet; symplectic Euler has the same
position recurrence and limit, tests/test_integrators.py); ``guard_cost`` times the
energy guard.

``hidem accuracy [--quick] [--out DIR]`` (DIR defaults to ./work_precision, with --quick
to the current directory) and ``bench/accuracy.py`` (the repository's docs/) write
work_precision.csv, .md and .png; the last line printed is one JSON object
(``summary``): per problem, law and scheme the fitted convergence order of each measure
and the dt where its error crosses 1e-3, and per ensemble observable the dt where the
dt-error rises above the seed spread.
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
from .simulation import AUTO_DT_FRACTION, INTEGRATORS, Simulation
from .walls import Plane, box

__all__ = [
    "SCHEMES", "SCHEME_NAMES", "FORMAL_ORDER", "MATERIAL", "RADIUS", "FRACTIONS",
    "QUICK_FRACTIONS", "BEYOND", "PROBLEMS", "ENSEMBLES", "REF_DIVISOR", "summary",
    "impact", "slide", "chain", "settle", "sweep", "ensemble", "measure_cost",
    "attach_errors", "ensemble_stats", "stability_thresholds", "guard_cost",
    "hertz_theory", "linear_theory", "nesterenko_speed", "write_outputs", "reading",
    "main", "register_cli",
]

#: the schemes of the core (Simulation.integrator), in report order
SCHEMES = tuple(INTEGRATORS)
#: their names in the report
SCHEME_NAMES = {"verlet": "velocity Verlet", "symplectic_euler": "symplectic Euler"}
#: their formal orders (the order lines of the plot)
FORMAL_ORDER = {"verlet": 2, "symplectic_euler": 1}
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
QUICK_FRACTIONS = (0.05, 0.1, 0.2, 0.5)
#: beyond the sweep, until a run fails (check_dt off)
BEYOND = (0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.3, 16.0)
#: the reference run is at min(fractions) / REF_DIVISOR (its own error from twice that)
REF_DIVISOR = 8
#: a ledger closure beyond this fraction of the energy scale marks a run as diverged
CLOSURE_LIMIT = 0.5
#: the error level of the summary
LEVEL = 1e-3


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


def _run(sim: Simulation, steps: int) -> dict:
    try:
        out = sim.run(steps=steps, progress=False)
    except HidemInstabilityError as e:
        raise _Failed("guard", str(e)) from None
    return out


def _closure(sim: Simulation, scale: float) -> float:
    c = sim.energies()["closure_error"]
    return abs(c) / scale if scale > 0 else float("nan")


def _check(values: dict, closure: float) -> None:
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad or not math.isfinite(closure) or closure > CLOSURE_LIMIT:
        raise _Failed("diverged", f"non-finite {bad} or ledger closure {closure:.3g} of the "
                                  f"energy scale")


def _result(out: dict, steps: int, seconds: float, values: dict, theory: dict,
            closure: float, **extra) -> dict:
    return {**out, "steps": steps, "seconds": seconds, "values": values, "theory": theory,
            "closure": closure, "status": "ok", "message": "", **extra}


def _failed(out: dict, steps: int, f: _Failed) -> dict:
    return {**out, "steps": steps, "seconds": float("nan"), "values": {}, "theory": {},
            "closure": float("nan"), "status": f.status, "message": f.message}


def _check_scheme(scheme: str) -> None:
    if scheme not in INTEGRATORS:
        raise ValueError(f"scheme = {scheme!r} is unknown: use one of {sorted(INTEGRATORS)}")


# ---------------------------------------------------------------------------------------
# the deterministic problems: each takes (law, fraction, scheme) and returns one result
# dict: dt [s], dt_critical [s], steps, seconds (wall time of the stepping, one core),
# values {measure: value}, theory {measure: value}, closure (relative), status, message
# ---------------------------------------------------------------------------------------

def _pair(law: str, mat: Material, speed: float, dt: Optional[float],
          scheme: str = "verlet") -> Simulation:
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, check_dt=False,
                     integrator=scheme)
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
    out = _run(sim, max_steps)
    a = np.array(rows)
    if not state["touched"] or a[-1, 1] > 0:
        raise _Failed("diverged", "the contact did not start and end within the run")
    return a, sim.step, out["seconds"]


def _duration(a: np.ndarray) -> float:
    t, y = a[:, 0], a[:, 1]
    pos = y > 0
    i0 = int(np.argmax(pos))
    i1 = i0 + int(np.flatnonzero(~pos[i0:])[0])

    def cut(i, j):
        return t[i] + (0.0 - y[i]) * (t[j] - t[i]) / (y[j] - y[i])

    return cut(i1 - 1, i1) - cut(i0 - 1, i0)


def impact(law: str, fraction: float, scheme: str = "verlet", speed: float = 1.0) -> dict:
    """Binary head-on impact of two spheres (radius RADIUS) at closing speed ``speed``
    [m/s], dt = fraction * critical_dt of the e = 0.5 scene. Values: restitution
    (e = 0.5 run, from the velocities after the contact), force_max [N] (largest sampled
    contact force) and duration [s] (zero crossings of the overlap, interpolated) of the
    e = 1 run; theory: 0.5, and Hertz or linear-oscillator theory."""
    _check_scheme(scheme)
    m = _mass(RADIUS, MATERIAL.density)
    mstar, rstar = m / 2, RADIUS / 2
    estar = MATERIAL.young / (2 * (1 - MATERIAL.poisson ** 2))
    damped = _mat(restitution=0.5, friction=0.0)
    elastic = _mat(restitution=1.0, friction=0.0)
    probe = _pair(law, damped, speed, None, scheme)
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
        s1 = _pair(law, elastic, speed, dt, scheme)
        s2 = _pair(law, damped, speed, dt, scheme)
        sims = [s1, s2]
        a1, n1, t1 = _impact_record(s1, budget)
        a2, n2, t2 = _impact_record(s2, budget)
        v = s2.velocities
        values = {"restitution": float(v[1, 0] - v[0, 0]) / speed,
                  "force_max": float(a1[:, 2].max()), "duration": _duration(a1)}
        ke0 = 0.5 * mstar * speed ** 2
        closure = max(_closure(s1, ke0), _closure(s2, ke0))
        steps = n1 + n2
        _check(values, closure)
    except _Failed as f:
        return _failed(out, steps, f)
    finally:
        for s in sims:
            s.close()
    theory = {"restitution": 0.5, "force_max": th["force_max"], "duration": th["duration"]}
    return _result(out, steps, t1 + t2, values, theory, closure)


#: launch speed of the slide problem [m/s] (the slide lasts 2 v0 / (7 mu g))
SLIDE_V0 = 0.1


def _slider(law: str, v0: float, dt: Optional[float], scheme: str = "verlet") -> Simulation:
    mat = _mat(restitution=0.5, friction=0.5)
    m = _mass(RADIUS, mat.density)
    if law == "hertz":
        es = mat.young / (1 - mat.poisson ** 2)
        d = (m * G / (4.0 / 3.0 * es * math.sqrt(RADIUS))) ** (2.0 / 3.0)
    else:
        d = m * G / mat.kn
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, gravity=(0, 0, -G),
                     check_dt=False, integrator=scheme)
    k = sim.add_material(mat)
    sim.add_wall(Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, RADIUS - d]], RADIUS, material=k, velocities=[[v0, 0, 0]])
    return sim


def slide(law: str, fraction: float, scheme: str = "verlet", v0: float = SLIDE_V0) -> dict:
    """A sphere sliding on a plane (mu = 0.5) until it rolls. Values: roll_time [s] and
    roll_speed [m/s] of the onset of rolling; theory t* = 2 v0 / (7 mu g), v* = 5 v0 / 7.

    The slip speed v_x - r w_y falls linearly while the sphere slides; the onset is where
    the straight line through the samples with slip in (0.1, 0.9) v0 reaches zero, and
    the speed there is the straight line through v_x on the same samples."""
    _check_scheme(scheme)
    mu = 0.5
    t_th = 2 * v0 / (7 * mu * G)
    v_th = 5 * v0 / 7
    probe = _slider(law, v0, None, scheme)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    steps = int(math.ceil(1.3 * t_th / dt))
    every = max(1, steps // 1500)
    out = {"dt": dt, "dt_critical": dtc}
    sim = _slider(law, v0, dt, scheme)
    rows = []

    def rec(s):
        v, w = s.velocities[0], s.angular_velocities[0]
        rows.append((s.time, v[0], v[0] - RADIUS * w[1]))

    rec(sim)
    sim.attach(rec, every=every)
    try:
        res = _run(sim, steps)
        a = np.array(rows)
        sel = (a[:, 2] > 0.1 * v0) & (a[:, 2] < 0.9 * v0)
        if sel.sum() < 3:
            raise _Failed("diverged", "too few sliding samples")
        ps = np.polyfit(a[sel, 0], a[sel, 2], 1)
        pv = np.polyfit(a[sel, 0], a[sel, 1], 1)
        t_on = -ps[1] / ps[0]
        values = {"roll_time": float(t_on), "roll_speed": float(np.polyval(pv, t_on))}
        closure = _closure(sim, 0.5 * sim.masses[0] * v0 ** 2)
        _check(values, closure)
    except _Failed as f:
        return _failed(out, sim.step, f)
    finally:
        sim.close()
    return _result(out, steps, res["seconds"], values,
                   {"roll_time": t_th, "roll_speed": v_th}, closure)


CHAIN_N = 40
CHAIN_SPAN = (10, 30)


def _chain(law: str, v0: float, dt: Optional[float], scheme: str = "verlet") -> Simulation:
    mat = _mat(restitution=1.0, friction=0.0)
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, check_dt=False,
                     integrator=scheme)
    k = sim.add_material(mat)
    x = 2 * RADIUS * np.arange(CHAIN_N)
    pos = np.column_stack([x, np.zeros(CHAIN_N), np.zeros(CHAIN_N)])
    vel = np.zeros((CHAIN_N, 3))
    vel[0, 0] = v0
    sim.add_particles(pos, RADIUS, material=k, velocities=vel)
    return sim


def chain(law: str, fraction: float, scheme: str = "verlet", v0: float = 1.0) -> dict:
    """Solitary wave in a chain of CHAIN_N touching Hertz spheres, the first struck at v0
    [m/s]. Values: wave_speed [m/s] between particles CHAIN_SPAN (arrival times of the
    velocity peaks, parabola-interpolated); theory ``nesterenko_speed`` of the measured
    peak particle velocity (also returned, peak_velocity [m/s])."""
    _check_scheme(scheme)
    if law != "hertz":
        raise ValueError("the chain problem is for the Hertz law only (a linear chain "
                         "carries no solitary wave)")
    probe = _chain(law, v0, None, scheme)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    v_est = nesterenko_speed(0.5 * v0, MATERIAL.young, MATERIAL.poisson, MATERIAL.density)
    steps = int(math.ceil(1.6 * 2 * RADIUS * CHAIN_N / v_est / dt))
    out = {"dt": dt, "dt_critical": dtc}
    sim = _chain(law, v0, dt, scheme)
    lo, hi = CHAIN_SPAN
    rows = []
    sim.attach(lambda s: rows.append(s.velocities[lo:hi + 1, 0]), every=1)
    try:
        res = _run(sim, steps)
        v = np.array(rows)            # (steps, hi - lo + 1)
        t = dt * np.arange(1, len(v) + 1)
        tp, vp = [], []
        for i in range(v.shape[1]):
            k = int(np.argmax(v[:, i]))
            if k == 0 or k == len(v) - 1:
                raise _Failed("diverged", f"no velocity peak at particle {lo + i}")
            y0, y1, y2 = v[k - 1, i], v[k, i], v[k + 1, i]
            den = y0 - 2 * y1 + y2
            s = 0.5 * (y0 - y2) / den if den != 0 else 0.0
            tp.append(t[k] + s * dt)
            vp.append(y1 - 0.25 * (y0 - y2) * s)
        xs = 2 * RADIUS * np.arange(lo, hi + 1)
        speed = float(np.polyfit(tp, xs, 1)[0])
        vm = float(np.mean(vp))
        vs = nesterenko_speed(vm, MATERIAL.young, MATERIAL.poisson, MATERIAL.density)
        values = {"wave_speed": speed}
        closure = _closure(sim, 0.5 * sim.masses[0] * v0 ** 2)
        _check(values, closure)
    except _Failed as f:
        return _failed(out, sim.step, f)
    finally:
        sim.close()
    return _result(out, steps, res["seconds"], values, {"wave_speed": vs}, closure,
                   peak_velocity=vm)


#: problem name -> (function, laws, primary measure)
PROBLEMS = {
    "impact": (impact, ("hertz", "linear"), "duration"),
    "slide": (slide, ("hertz", "linear"), "roll_time"),
    "chain": (chain, ("hertz",), "wave_speed"),
}


# ---------------------------------------------------------------------------------------
# the many-body scene: statistics over seeds
# ---------------------------------------------------------------------------------------

#: spheres of the settling scene, its duration [s], the seeds of the ensemble
SETTLE_N = 100
SETTLE_TIME = 0.1
SEEDS = (1, 2, 3, 4, 5)
#: the settling sweep (the smallest is the ensemble's reference)
SETTLE_FRACTIONS = (0.1, 0.2, 0.35, 0.5, 1.0)
#: the --quick ensembles: fractions, spheres, duration [s]
QUICK_SETTLE = ((0.15, 0.4, 1.0), 40, 0.06)
#: the kinetic-energy samples of a settling run
SETTLE_SAMPLES = 200
#: the kinetic energy has decayed at this fraction of its peak
KE_DECAY = 1e-2
#: solid fraction of the random pour
POUR_FRACTION = 0.25


def _settle_box(n: int) -> tuple:
    """Side of the box floor [m] (a bed about as high as wide at solid fraction 0.6) and
    the height of the pour [m] (solid fraction 0.3)."""
    v1 = _mass(RADIUS, 1.0)
    side = (n * v1 / 0.6) ** (1.0 / 3.0)
    return side, n * v1 / (POUR_FRACTION * side * side)


def _settle_scene(law: str, n: int, dt: Optional[float], seed: int = 7,
                  scheme: str = "verlet") -> Simulation:
    from .packing import random_box  # noqa: PLC0415
    side, h0 = _settle_box(n)
    sim = Simulation(law=law, dt=1.0 if dt is None else dt, gravity=(0, 0, -G),
                     check_dt=False, integrator=scheme)
    k = sim.add_material(_mat(restitution=0.5, friction=0.5))
    sim.add_walls(box((0, 0, 0), (side, side, 1.5 * h0)))   # wall 4: the floor (z = 0)
    pos, r = random_box(n, RADIUS, (0, 0, 0), (side, side, h0), rng=seed,
                        max_fraction=POUR_FRACTION + 0.01)
    sim.add_particles(pos, r, material=k)
    return sim


def _cap_volume(z: np.ndarray, r: np.ndarray, zc: float) -> float:
    """Volume [m^3] of the spheres (centres at heights z, radii r) below the plane z = zc:
    spherical caps of height h, pi h^2 (3 r - h) / 3."""
    h = np.clip(zc - (z - r), 0.0, 2.0 * r)
    return float(np.sum(math.pi * h * h * (3.0 * r - h) / 3.0))


def _ke_decay_time(t: np.ndarray, ke: np.ndarray) -> float:
    """Time [s] from the kinetic-energy peak to the first sample below KE_DECAY of it
    (log-linear between the samples around it); nan if it does not decay in the run."""
    k = int(np.argmax(ke))
    below = np.flatnonzero(ke[k:] < KE_DECAY * ke[k])
    if len(below) == 0:
        return float("nan")
    j = k + int(below[0])
    a, b = math.log(ke[j - 1]), math.log(max(ke[j], 1e-300))
    w = (math.log(KE_DECAY * ke[k]) - a) / (b - a) if b != a else 1.0
    return float(t[j - 1] + w * (t[j] - t[j - 1]) - t[k])


def settle(law: str, fraction: float, scheme: str = "verlet", seed: int = 1,
           n: Optional[int] = None, duration: Optional[float] = None) -> dict:
    """n spheres (default SETTLE_N) poured at random into a box settle for ``duration``
    (default SETTLE_TIME) [s], pour ``seed``. Values: packing_fraction (solid fraction of
    the lower half of the bed, z < side / 2), coordination (pair contacts per sphere),
    ke_decay_time [s], wall_pressure [Pa] (the floor's normal force over its area), all
    at the end; closure relative to the potential energy released."""
    _check_scheme(scheme)
    n = SETTLE_N if n is None else n
    duration = SETTLE_TIME if duration is None else duration
    probe = _settle_scene(law, n, None, seed, scheme)
    dtc = probe.critical_dt
    probe.close()
    dt = fraction * dtc
    out = {"dt": dt, "dt_critical": dtc, "seed": seed}
    sim = _settle_scene(law, n, dt, seed, scheme)
    side, _ = _settle_box(n)
    rows = []
    sim.attach(lambda s: rows.append((s.time, s.energies()["kinetic"])),
               interval=duration / SETTLE_SAMPLES)
    pe0 = sim.energies()["potential"]
    steps = int(round(duration / dt))
    try:
        res = _run(sim, steps)
        a = np.array(rows)
        pos, rad = sim.positions, sim.radii
        values = {
            "packing_fraction": _cap_volume(pos[:, 2], rad, side / 2) / (side * side * side / 2),
            "coordination": 2.0 * sim.counts()["pair_contacts"] / n,
            "ke_decay_time": _ke_decay_time(a[:, 0], a[:, 1]),
            "wall_pressure": -float(sim.wall_state(4)["force"][2]) / (side * side),
        }
        closure = _closure(sim, abs(pe0 - sim.energies()["potential"]))
        # a bed still moving at the end has no decay time (nan), which is no divergence
        _check({m: v for m, v in values.items() if m != "ke_decay_time"}, closure)
    except _Failed as f:
        return _failed(out, sim.step, f)
    finally:
        sim.close()
    return _result(out, steps, res["seconds"], values, {}, closure)


#: ensemble name -> (function, laws)
ENSEMBLES = {"settle": (settle, ("hertz", "linear"))}


def ensemble(law: str, scheme: str = "verlet", fractions=SETTLE_FRACTIONS, seeds=SEEDS,
             n: Optional[int] = None, duration: Optional[float] = None, log=None) -> list:
    """``settle`` for every fraction and seed; a list of result dicts (problem "settle")."""
    rows = []
    for f in fractions:
        for seed in seeds:
            t0 = time.perf_counter()
            r = settle(law, f, scheme, seed, n, duration)
            r.update(problem="settle", law=law, scheme=scheme, fraction=f, role="sweep")
            rows.append(r)
            if log:
                vals = ", ".join(f"{m} {v:.4g}" for m, v in r["values"].items())
                print(f"settle  {law:6s} {scheme:16s} dt = {f:6.3f} dtc seed {seed}  "
                      f"{r['status']:8s} {vals}  [{time.perf_counter() - t0:.1f} s]",
                      file=log, flush=True)
    return rows


def ensemble_stats(rows: list) -> dict:
    """Per (law, scheme) of the settle rows: per fraction and measure the ensemble mean,
    the spread (sample standard deviation over the seeds, relative to the reference's
    mean) and the dt-error |mean - mean_ref| / |mean_ref| against the ensemble at the
    smallest fraction (the reference; its own error is spread / sqrt(seeds)); and per
    measure the fraction and dt [s] from which on the dt-error stays above the spread
    (log-log interpolation; None if it does not end above it). Fractions where any seed failed are
    left out. Returns {(law, scheme): {"fractions": [...], "measures": {m: {...}}}}."""
    out: dict = {}
    groups: dict = {}
    for r in rows:
        if r.get("problem") == "settle":
            groups.setdefault((r["law"], r["scheme"]), []).append(r)
    for key, sub in groups.items():
        fr = sorted({r["fraction"] for r in sub})
        ok = [f for f in fr if all(r["status"] == "ok" for r in sub if r["fraction"] == f)]
        if len(ok) < 2:
            continue
        ref_f = ok[0]
        meas = list(next(r for r in sub if r["fraction"] == ref_f)["values"])
        res = {"fractions": ok, "reference_fraction": ref_f, "measures": {}}
        for m in meas:
            def vals(f, m=m):
                return np.array([r["values"][m] for r in sub if r["fraction"] == f])
            ref = vals(ref_f)
            mref = float(np.mean(ref))
            spread = float(np.std(ref, ddof=1)) / abs(mref) if len(ref) > 1 and mref else \
                float("nan")
            means, errs, dts = [], [], []
            for f in ok:
                v = vals(f)
                means.append(float(np.mean(v)))
                errs.append(abs(float(np.mean(v)) - mref) / abs(mref) if mref else float("nan"))
                dts.append(next(r["dt"] for r in sub if r["fraction"] == f))
            # the dt-error has risen above the spread where it stays above it at every
            # larger step: a single excursion is the noise of the means (the difference
            # of two means of 5 seeds has a spread of 0.63 of one seed's)
            cross_f = cross_dt = None
            i = len(ok)
            while i > 1 and errs[i - 1] > spread:
                i -= 1
            if i < len(ok):
                # between the last step within the spread and the next (at the last one
                # when it has no error to interpolate from: the reference)
                w = 0.0
                if errs[i - 1] > 0:
                    w = math.log(spread / errs[i - 1]) / math.log(errs[i] / errs[i - 1])
                cross_f = math.exp(math.log(ok[i - 1]) + w * math.log(ok[i] / ok[i - 1]))
                cross_dt = math.exp(math.log(dts[i - 1]) + w * math.log(dts[i] / dts[i - 1]))
            res["measures"][m] = {"mean": means, "error": errs, "dt": dts, "spread": spread,
                                  "reference_mean": mref,
                                  "reference_error": spread / math.sqrt(len(ref)),
                                  "fraction_above_spread": cross_f,
                                  "dt_above_spread": cross_dt}
        out[key] = res
    return out


# ---------------------------------------------------------------------------------------
# the cost of a step on a real scene
# ---------------------------------------------------------------------------------------

def measure_cost(n: int = 100000, schemes=SCHEMES, steps: int = 20, rounds: int = 5,
                 settle: bool = True, log=None) -> dict:
    """Wall seconds per step [s] of hidem.scenes.dense_box(n) (Hertz, mu = 0.5, the
    settled packing of bench/cundall.py, from its cache; one core, regions = 1) with each
    scheme, at its dt="auto" step, median of ``rounds`` alternating runs of ``steps``
    steps after a warm-up. A packing that is not cached is settled first (minutes, once;
    then cached), unless ``settle`` is False: then a block of at most 10^4 spheres is
    poured and not settled (fewer contacts, cheaper per step) and its time per step is
    scaled by n / block (settled = False says so). Returns n, dt_critical [s], settled,
    measured_n, step_seconds {scheme: s}."""
    from . import scenes  # noqa: PLC0415
    cached = scenes.dense_box_cache_file(n).is_file()
    m = n if (cached or settle) else min(n, 10000)
    sim = scenes.dense_box(m, settle=cached or settle)
    sim.prepare()
    dtc = sim.critical_dt
    times: dict = {s: [] for s in schemes}
    for s in schemes:                    # warm-up
        sim.integrator = s
        sim.run(steps=2, progress=False)
    for _ in range(rounds):
        for s in schemes:
            sim.integrator = s
            times[s].append(sim.run(steps=steps, progress=False)["seconds"] / steps)
    sim.close()
    res = {"n": n, "dt_critical": dtc, "settled": cached or settle, "measured_n": m,
           "step_seconds": {s: float(np.median(v)) * n / m for s, v in times.items()}}
    if log:
        print(f"cost: dense_box({m}) {'settled' if res['settled'] else 'poured, not settled'}"
              f", per step of {n}: " + ", ".join(f"{s} {v * 1e3:.1f} ms" for s, v in
                                                 res["step_seconds"].items()),
              file=log, flush=True)
    return res


def run_seconds(cost: dict, scheme: str, fraction: float) -> float:
    """Wall seconds per simulated second [s/s] of the cost scene (``measure_cost``) at
    dt = fraction * its critical step: step_seconds / (fraction dtc)."""
    return cost["step_seconds"][scheme] / (fraction * cost["dt_critical"])


# ---------------------------------------------------------------------------------------
# the sweep and its errors against the converged discrete solution
# ---------------------------------------------------------------------------------------

def sweep(problems=tuple(PROBLEMS), laws=("hertz", "linear"), schemes=SCHEMES,
          fractions=FRACTIONS, beyond=BEYOND, log=None) -> list:
    """Run every deterministic problem for every law and scheme: the reference at
    min(fractions) / REF_DIVISOR (role "reference") and at twice that step (role
    "reference2", for the reference's own error), then dt = fraction * critical_dt
    (role "sweep") and the ``beyond`` fractions until the first run that fails. Returns
    the result dicts (problem, law, scheme, fraction, role, dt [s], dt_critical [s],
    steps, seconds [s], values, theory, closure, status, message) with their errors
    (``attach_errors``)."""
    rows = []
    fmin = min(fractions)
    for name in problems:
        fn, plaws, _ = PROBLEMS[name]
        for law in laws:
            if law not in plaws:
                continue
            for scheme in schemes:
                plan = [(fmin / REF_DIVISOR, "reference"), (2 * fmin / REF_DIVISOR, "reference2")]
                plan += [(f, "sweep") for f in fractions] + [(f, "beyond") for f in beyond]
                for f, role in plan:
                    if role == "beyond" and rows and rows[-1]["status"] != "ok":
                        break
                    t0 = time.perf_counter()
                    r = fn(law, f, scheme)
                    r.update(problem=name, law=law, scheme=scheme, fraction=f, role=role)
                    rows.append(r)
                    if log:
                        vals = ", ".join(f"{m} {v:.6g}" for m, v in r["values"].items())
                        print(f"{name:7s} {law:6s} {scheme:16s} dt = {f:8.5f} dtc {role:10s} "
                              f"{r['status']:8s} {vals}  closure {r['closure']:.2g}  "
                              f"[{time.perf_counter() - t0:.1f} s]", file=log, flush=True)
    attach_errors(rows)
    return rows


def attach_errors(rows: list) -> None:
    """Set, on every ok row of a deterministic problem, errors {measure: |q - q_ref| /
    |q_ref|} against the row of role "reference" of its (problem, law, scheme), and on
    that reference reference_error {measure: |q_ref - q_ref2| / |q_ref|} (its own error,
    from the run at twice its step) and theory_gap {measure: |q_ref - theory| /
    |theory|}. Rows of a group without a reference get no errors."""
    refs = {}
    for r in rows:
        if r.get("role") in ("reference", "reference2") and r["status"] == "ok":
            refs[(r["problem"], r["law"], r["scheme"], r["role"])] = r
    for r in rows:
        r.setdefault("errors", {})
        if r["status"] != "ok" or r.get("problem") not in PROBLEMS:
            continue
        ref = refs.get((r["problem"], r["law"], r["scheme"], "reference"))
        if ref is None:
            continue
        r["errors"] = {m: abs(v - ref["values"][m]) / abs(ref["values"][m])
                       for m, v in r["values"].items() if ref["values"].get(m)}
        if r["role"] == "reference":
            ref2 = refs.get((r["problem"], r["law"], r["scheme"], "reference2"))
            r["reference_error"] = {m: (abs(ref2["values"][m] - v) / abs(v) if ref2 else
                                        float("nan")) for m, v in r["values"].items()}
            r["theory_gap"] = {m: abs(v - r["theory"][m]) / abs(r["theory"][m])
                               for m, v in r["values"].items() if r["theory"].get(m)}


def _order(pts: list, floor: float = 0.0):
    """Least-squares slope of log(error) on log(dt) over (dt, error) points with error
    above ``floor`` (None with fewer than 2)."""
    fit = [(math.log(dt), math.log(e)) for dt, e in pts if e > floor and math.isfinite(e)]
    if len(fit) < 2:
        return None
    xm = sum(x for x, _ in fit) / len(fit)
    ym = sum(y for _, y in fit) / len(fit)
    sxx = sum((x - xm) ** 2 for x, _ in fit)
    return sum((x - xm) * (y - ym) for x, y in fit) / sxx if sxx > 0 else None


def _crossing(pts: list, level: float):
    """First (fraction, dt) where the error of (fraction, dt, error) points, in order of
    dt, rises through ``level`` (log-log interpolation); (None, None) if none does."""
    for (f0, d0, e0), (f1, d1, e1) in zip(pts, pts[1:]):
        if e0 < level <= e1 and e0 > 0:
            w = math.log(level / e0) / math.log(e1 / e0)
            return (math.exp(math.log(f0) + w * math.log(f1 / f0)),
                    math.exp(math.log(d0) + w * math.log(d1 / d0)))
    return None, None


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
# the summary line and the reading
# ---------------------------------------------------------------------------------------

def _within(pts: list, level: float):
    """The largest fraction of (fraction, dt, error) points, in order of dt, up to which
    every error is <= level (None when the first is above it)."""
    best = None
    for f, _, e in pts:
        if not e <= level:
            break
        best = f
    return best


def summary(rows: list, cost: Optional[dict] = None, level: float = LEVEL) -> dict:
    """The sweep's figures, per problem, law and scheme and measure: order (least-squares
    slope of log error on log dt over the ok runs at steps up to the critical one whose
    error is above twice the reference's own error), dt_at_level [s] and
    fraction_at_level (where the error first rises through ``level``, log-log
    interpolated; None if it does not), fraction_within_level (the largest fraction up to
    which every error is within it), run_seconds_at_level (wall s per simulated s of the
    cost scene there, with ``cost``), points, reference_error, theory_gap; per ensemble
    observable (law, scheme): order, spread (relative), fraction_above_spread,
    dt_above_spread [s], run_seconds_above_spread; and the one-line ``reading``."""
    probs: dict = {}
    groups: dict = {}
    refs = {}
    for r in rows:
        if r.get("problem") not in PROBLEMS or r.get("status") != "ok":
            continue
        key = (r["problem"], r["law"], r.get("scheme", "verlet"))
        if r.get("role") == "reference":
            refs[key] = r
        if r.get("role", "sweep") in ("sweep", "beyond") and r["fraction"] <= 1.0:
            for m, e in r.get("errors", {}).items():
                groups.setdefault(key + (m,), []).append((r["fraction"], r["dt"], e))
    for (prob, law, scheme, m), pts in groups.items():
        pts.sort()
        ref = refs.get((prob, law, scheme), {})
        own = ref.get("reference_error", {}).get(m, float("nan"))
        floor = 2 * own if math.isfinite(own) else 0.0
        f_at, dt_at = _crossing(pts, level)
        d = {"order": _order([(dt, e) for _, dt, e in pts], floor), "dt_at_level": dt_at,
             "fraction_at_level": f_at, "fraction_within_level": _within(pts, level),
             "run_seconds_at_level": (run_seconds(cost, scheme, f_at)
                                      if cost and f_at else None),
             "points": len(pts), "reference_error": own if math.isfinite(own) else None,
             "theory_gap": ref.get("theory_gap", {}).get(m)}
        probs.setdefault(prob, {}).setdefault(law, {}).setdefault(scheme, {})[m] = d
    ens: dict = {}
    for (law, scheme), st in ensemble_stats(rows).items():
        for m, d in st["measures"].items():
            pts = [(dt, e) for dt, e in zip(d["dt"], d["error"])][1:]
            f = d["fraction_above_spread"]
            ens.setdefault("settle", {}).setdefault(law, {}).setdefault(scheme, {})[m] = {
                "order": _order(pts, d["reference_error"]), "spread": d["spread"],
                "fraction_above_spread": f, "dt_above_spread": d["dt_above_spread"],
                "run_seconds_above_spread": run_seconds(cost, scheme, f) if cost and f
                else None}
    out = {"schemes": list(dict.fromkeys(r.get("scheme", "verlet") for r in rows)),
           "level": level, "cost": cost, "problems": probs, "ensembles": ens}
    out["reading"] = reading(out)
    return out


def reading(s: dict) -> str:
    """One line for the user from a ``summary``: per scheme the largest dt (fraction of
    the critical step) at which every deterministic problem's primary measure is within
    the level, its run time on the cost scene, and the dt at which the settling
    statistics leave their seed spread; then the scheme that allows the largest step
    (per-step costs within 25 % count as equal: the schemes make the same passes over
    the particles, and a shared machine's timing noise is of that size)."""
    parts = []
    allowed = {}
    for scheme in s["schemes"]:
        fr = []
        for prob, (_, laws, prim) in PROBLEMS.items():
            for law in laws:
                d = s["problems"].get(prob, {}).get(law, {}).get(scheme, {}).get(prim)
                if d is not None:
                    fr.append(d["fraction_within_level"] or 0.0)
        if not fr:
            continue
        f = min(fr)
        rs = run_seconds(s["cost"], scheme, f) if s.get("cost") and f > 0 else None
        ens_all = [d for law in s["ensembles"].get("settle", {}).values()
                   for d in law.get(scheme, {}).values()]
        ens = [d["fraction_above_spread"] for d in ens_all if d["fraction_above_spread"]]
        txt = f"{SCHEME_NAMES[scheme]} up to dt = {f:g} critical_dt" if f > 0 else \
            f"{SCHEME_NAMES[scheme]} not even at the smallest step"
        if rs:
            txt += f" ({rs:.3g} wall s per simulated s of 10^5 spheres)"
        if ens:
            txt += (f", settling statistics within their seed spread up to dt = "
                    f"{min(ens):.2g} critical_dt")
        elif ens_all:
            txt += ", settling statistics within their seed spread at every step tested"
        parts.append(txt)
        allowed[scheme] = f
    if not parts:
        return ""
    head = f"For a {s['level']:g} time-step error on every single-contact problem: "
    tail = "."
    if len(allowed) > 1:
        best = max(allowed.values())
        top = [k for k, v in allowed.items() if v == best]
        cost = (s.get("cost") or {}).get("step_seconds", {})
        if len(top) == 1:
            tail = f"; {SCHEME_NAMES[top[0]]} allows the largest step."
        elif cost and all(k in cost for k in top) and \
                max(cost[k] for k in top) / min(cost[k] for k in top) > 1.25:
            k = min(top, key=lambda k: cost[k])
            tail = f"; the same step for both, {SCHEME_NAMES[k]} cheaper per step."
        else:
            tail = ("; the same step and cost per step for both (the default, velocity "
                    "Verlet, is second order where positions matter).")
    return head + "; ".join(parts) + tail


# ---------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------

_CSV_FIELDS = ("problem", "law", "scheme", "role", "seed", "fraction", "dt", "dt_critical",
               "steps", "seconds", "run_seconds", "measure", "value", "theory", "error",
               "reference_error", "theory_gap", "closure", "status", "message")


def _flat(rows: list, cost: Optional[dict]) -> list:
    out = []
    for r in rows:
        base = {k: r.get(k, "") for k in _CSV_FIELDS}
        base["run_seconds"] = run_seconds(cost, r["scheme"], r["fraction"]) if cost else ""
        if r["status"] == "ok":
            for m, v in r["values"].items():
                out.append({**base, "measure": m, "value": v,
                            "theory": r.get("theory", {}).get(m, ""),
                            "error": r.get("errors", {}).get(m, ""),
                            "reference_error": r.get("reference_error", {}).get(m, ""),
                            "theory_gap": r.get("theory_gap", {}).get(m, "")})
        else:
            out.append({**base, "measure": "", "value": float("nan"), "theory": "",
                        "error": float("nan"), "reference_error": "", "theory_gap": ""})
    return out


def _first_failure(rows: list, problem: str, law: str, scheme: str):
    sub = [r for r in rows if r["problem"] == problem and r["law"] == law
           and r["scheme"] == scheme and r.get("role", "sweep") in ("sweep", "beyond")]
    ok = [r["fraction"] for r in sub if r["status"] == "ok"]
    bad = [r for r in sub if r["status"] != "ok"]
    return (max(ok) if ok else None), (bad[0] if bad else None)


def write_outputs(rows: list, out_dir, thresholds: Optional[list] = None,
                  guard: Optional[dict] = None, quick: bool = False,
                  seconds: Optional[float] = None, cost: Optional[dict] = None) -> dict:
    """Write work_precision.csv, .md and .png into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"work_precision.{k}" for k in ("csv", "md", "png")}
    flat = _flat(rows, cost)
    for t in thresholds or ():
        flat.append({"problem": f"threshold: {t['scene']}", "law": t["law"],
                     "scheme": "verlet", "role": "threshold", "fraction": t["lo"],
                     "measure": "stable_up_to", "value": t["hi"],
                     "status": f"e={t['restitution']} mu={t['friction']} {t['note']}".strip(),
                     "message": "fraction = largest stable dt / estimate, value = "
                                "smallest unstable"})
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_CSV_FIELDS)
        w.writeheader()
        for r in flat:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    s = summary(rows, cost)
    paths["md"].write_text(_markdown(rows, s, thresholds, guard, quick, seconds, cost))
    _plot(rows, s, thresholds, cost, paths["png"])
    return paths


def _fmt(x, spec=".2e"):
    if x is None or x == "" or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _cost_words(cost: Optional[dict]) -> str:
    if not cost:
        return "wall time of the run itself"
    st = ", ".join(f"{SCHEME_NAMES[k]} {v * 1e3:.1f} ms" for k, v in
                   cost["step_seconds"].items())
    how = "settled" if cost["settled"] else \
        f"timed on {cost['measured_n']} poured, unsettled spheres (no cached packing), scaled"
    return (f"wall seconds per simulated second of hidem.scenes.dense_box({cost['n']}) "
            f"({how}) on one core at that fraction of its critical step "
            f"({cost['dt_critical']:.3e} s): a step measured at dt=\"auto\" ({st} per "
            f"step), scaled by 1/dt")


def _markdown(rows, s, thresholds, guard, quick, seconds, cost) -> str:
    L = ["# Work-precision of hidem: time-step error against run time", "",
         f"**Reading:** {s['reading']}", "",
         f"Generated by `bench/accuracy.py{' --quick' if quick else ''}` "
         f"(= `hidem accuracy`){'' if seconds is None else f' in {seconds:.0f} s'} "
         f"(the machine may have been shared). Schemes: "
         + ", ".join(f"**{SCHEME_NAMES[k]}** (`integrator=\"{k}\"`, order "
                     f"{FORMAL_ORDER[k]})" for k in s["schemes"])
         + f" (docs/integrators.md). Spheres of radius {RADIUS * 1e3:g} mm, E = "
         f"{MATERIAL.young:.3g} Pa, nu = {MATERIAL.poisson}, rho = {MATERIAL.density:g} "
         f"kg/m^3, kn = {MATERIAL.kn:g} N/m (linear law). dt is a fraction of "
         f"`critical_dt` of each scene; dt=\"auto\" is {AUTO_DT_FRACTION}. Errors are "
         f"time-step errors, relative to the converged discrete solution of the same "
         f"model and scheme (a run at 1/{REF_DIVISOR} of the smallest step; its own error "
         f"from the run at twice its step); the gap of that solution to theory is given "
         f"apart. Run time (x-axis): {_cost_words(cost)}. Closure: the energy ledger's "
         f"closure error over the energy scale of the run. See docs/stability.md for the "
         f"critical step and the measured stability limits.", ""]
    for name, (_, plaws, prim) in PROBLEMS.items():
        sub = [r for r in rows if r["problem"] == name]
        if not sub:
            continue
        measures = list(dict.fromkeys(m for r in sub for m in r["values"]))
        L += [f"## {name}", "", PROBLEMS_DOC.get(name, ""), ""]
        for law in plaws:
            for scheme in s["schemes"]:
                ref = next((r for r in sub if r["law"] == law and r["scheme"] == scheme
                            and r.get("role") == "reference" and r["status"] == "ok"), None)
                if ref is None:
                    continue
                fits = s["problems"].get(name, {}).get(law, {}).get(scheme, {})
                L.append(f"**{law}, {SCHEME_NAMES[scheme]}**: reference at dt/dtc = "
                         f"{ref['fraction']:g}: "
                         + "; ".join(f"{m} = {ref['values'][m]:.7g} (own error "
                                     f"{_fmt(ref['reference_error'].get(m))}, gap to "
                                     f"theory {_fmt(ref['theory_gap'].get(m))})"
                                     for m in measures if m in ref["values"])
                         + ". Fitted order: "
                         + ", ".join(f"{m} {_fmt(fits.get(m, {}).get('order'), '.2f')}"
                                     for m in measures) + ".")
                L.append("")
        head = "| law | scheme | dt/dtc | dt [s] | run s/s | " + \
            " | ".join(measures) + " | closure | status |"
        L += [head, "|" + "---|" * (head.count("|") - 1)]
        for r in sub:
            if r.get("role") not in ("sweep", "beyond"):
                continue
            errs = " | ".join(_fmt(r.get("errors", {}).get(m)) for m in measures)
            st = r["status"] if r["status"] == "ok" else \
                f"{r['status']}: {r['message'][:90]}"
            mark = " (auto)" if abs(r["fraction"] - AUTO_DT_FRACTION) < 1e-12 else ""
            rs = run_seconds(cost, r["scheme"], r["fraction"]) if cost else r["seconds"]
            L.append(f"| {r['law']} | {r['scheme']} | {r['fraction']:g}{mark} | "
                     f"{_fmt(r['dt'], '.3e')} | {_fmt(rs, '.3g')} | {errs} | "
                     f"{_fmt(r['closure'], '.1e')} | {st} |")
        L.append("")
        for law in plaws:
            for scheme in s["schemes"]:
                ok, bad = _first_failure(rows, name, law, scheme)
                if bad is not None:
                    L.append(f"- {law}, {scheme}: runs fine up to dt = {ok:g} of the "
                             f"estimate; at {bad['fraction']:g} it {bad['status']}: "
                             f"{bad['message'][:160]}")
                elif ok is not None:
                    L.append(f"- {law}, {scheme}: no failure up to dt = {ok:g} of the "
                             f"estimate")
        L.append("")
    st = ensemble_stats(rows)
    if st:
        L += ["## settle (statistics over seeds)", "", PROBLEMS_DOC["settle"], "",
              "| law | scheme | dt/dtc | " + " | ".join(
                  f"{m} mean (dt-error)" for m in next(iter(st.values()))["measures"]) + " |",
              "|---|---|---|" + "---|" * len(next(iter(st.values()))["measures"])]
        for (law, scheme), d in st.items():
            for i, f in enumerate(d["fractions"]):
                cells = " | ".join(f"{md['mean'][i]:.4g} ({_fmt(md['error'][i])})"
                                   for md in d["measures"].values())
                L.append(f"| {law} | {scheme} | {f:g} | {cells} |")
        L.append("")
        for (law, scheme), d in st.items():
            L.append(f"- {law}, {scheme}: seed spread (relative std over "
                     f"{len(SEEDS)} seeds) and the dt/dtc where the dt-error rises above "
                     f"it: " + "; ".join(
                         f"{m} {md['spread']:.2g}, "
                         f"{_fmt(md['fraction_above_spread'], '.2g')}"
                         for m, md in d["measures"].items()))
        L.append("")
    if thresholds:
        L += ["## Stability limits of persistent contacts (bisection on dt, velocity Verlet)",
              "", "dt / critical_dt of the scene at which the run is still stable (lo) and "
              "is not (hi): the guard stopped it, or its ledger stopped closing (energy "
              "created by the integration). Estimate = 1. Symplectic Euler shares the "
              "position recurrence and so the limits (tests/test_integrators.py).", "",
              "| scene | law | e | mu | stable up to | unstable at | note |",
              "|---|---|---|---|---|---|---|"]
        for t in thresholds:
            L.append(f"| {t['scene']} | {t['law']} | {t['restitution']} | {t['friction']} | "
                     f"{_fmt(t['lo'], '.3g')} | {_fmt(t['hi'], '.3g')} | {t['note']} |")
        L.append("")
    else:
        L += ["The bisected stability limits of persistent contacts are in "
              "docs/stability.md (this report was made without them: `--no-thresholds`, "
              "or `--quick`).", ""]
    if guard:
        L += ["## Cost of the energy guard", "",
              f"hidem.scenes.dense_box({guard['n']}) (the scene of bench/cundall.py), "
              f"{guard['steps']} steps per run, median of alternating runs: guard on "
              f"{guard['seconds_on']:.3f} s, off {guard['seconds_off']:.3f} s: "
              f"**{100 * guard['cost']:+.1f} %**. (The energy sums it compares are fused "
              f"into the second half kick and computed either way.)", ""]
    return "\n".join(L) + "\n"


PROBLEMS_DOC = {
    "impact": "Two spheres head-on at 1 m/s. restitution: e = 0.5 run (theory: the e "
              "asked); force_max, duration: e = 1 run (theory: Hertz, Johnson 1985, or "
              "the linear oscillator).",
    "slide": f"A sphere launched at {SLIDE_V0} m/s on a plane (mu = 0.5): time and speed of "
             "the onset of rolling (theory: t* = 2 v0 / (7 mu g), v* = 5 v0 / 7).",
    "chain": "40 touching Hertz spheres, the first struck at 1 m/s: solitary-wave speed "
             "(theory: Nesterenko's V_s = (4/5)^(2/5) c^(4/5) v_m^(1/5), c^2 = 2E / (pi rho "
             "(1 - nu^2)); Hertz only).",
    "settle": f"{SETTLE_N} spheres poured into a box settle for {SETTLE_TIME} s (mu = 0.5, "
              f"e = 0.5), {len(SEEDS)} pours: packing fraction of the lower half of the "
              f"bed, coordination number, kinetic-energy decay time (peak to 1e-2 of it), "
              f"floor pressure [Pa]. dt-error = |ensemble mean - mean at the smallest "
              f"step| / that mean, against the seed-to-seed spread.",
}


_STYLE = {"verlet": "-", "symplectic_euler": "--"}
_MARK = {"verlet": "o", "symplectic_euler": "s"}


def _xval(cost, r):
    return run_seconds(cost, r["scheme"], r["fraction"]) if cost else r["seconds"]


def _plot(rows, s, thresholds, cost, path) -> None:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    import matplotlib.ticker  # noqa: PLC0415
    fig, axes = plt.subplots(3, 3, figsize=(17, 14))
    xlabel = ("wall s per simulated s, 10^5 dense spheres, one core\n(measured at "
              "dt=\"auto\", scaled by 1/dt)" if cost else "wall time of the run [s]")
    panels = [(p, law) for p, (_, laws, _) in PROBLEMS.items() for law in laws]
    st = ensemble_stats(rows)
    k = 0
    for prob, law in panels:
        sub = [r for r in rows if r["problem"] == prob and r["law"] == law]
        if not sub:
            continue
        ax = axes.flat[k]
        k += 1
        measures = list(dict.fromkeys(m for r in sub for m in r["values"]))
        notes = []
        for scheme in s["schemes"]:
            pts_s = [r for r in sub if r["scheme"] == scheme and r["status"] == "ok"
                     and r.get("role") in ("sweep", "beyond") and r["fraction"] <= 1.0]
            for mi, m in enumerate(measures):
                pts = [(_xval(cost, r), r["errors"][m], r["fraction"]) for r in pts_s
                       if r.get("errors", {}).get(m, 0) > 0]
                if not pts:
                    continue
                x, y, f = map(np.array, zip(*pts))
                ax.loglog(x, y, _STYLE[scheme] + _MARK[scheme], color=f"C{mi}", ms=4,
                          label=f"{m} ({SCHEME_NAMES[scheme]})")
                a = np.flatnonzero(np.abs(f - AUTO_DT_FRACTION) < 1e-12)
                if len(a):
                    ax.loglog(x[a], y[a], "*", ms=13, mfc="none", mec="k")
            # the scheme's order line through the primary measure's coarsest point
            prim = PROBLEMS[prob][2]
            pp = sorted((r["fraction"], _xval(cost, r), r["errors"][prim]) for r in pts_s
                        if r.get("errors", {}).get(prim, 0) > 0)
            if pp:
                f0, x0, y0 = pp[-1]
                xs = np.array([x0, x0 * 30])
                p = FORMAL_ORDER[scheme]
                ax.loglog(xs, y0 * (xs / x0) ** (-p), _STYLE[scheme], color="0.5", lw=0.8)
                ax.text(xs[1], y0 * 30.0 ** (-p), f" order {p}", fontsize=7, color="0.4")
            ref = next((r for r in sub if r["scheme"] == scheme and r.get("role") ==
                        "reference" and r["status"] == "ok"), None)
            if ref:
                notes.append(f"{SCHEME_NAMES[scheme]}: ref. own error "
                             + ", ".join(f"{_fmt(ref['reference_error'].get(m), '.0e')}"
                                         for m in measures)
                             + "; gap to theory "
                             + ", ".join(f"{_fmt(ref['theory_gap'].get(m), '.0e')}"
                                         for m in measures))
        ax.axhline(LEVEL, color="k", lw=0.6, ls=":")
        ax.set_title(f"{prob}, {law}: error vs converged discrete solution", fontsize=10)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel("relative time-step error")
        ax.grid(True, which="both", alpha=0.3)
        if notes:
            ax.text(0.02, 0.02, f"({', '.join(measures)})\n" + "\n".join(notes),
                    transform=ax.transAxes, fontsize=6, va="bottom",
                    bbox={"fc": "w", "alpha": 0.8, "lw": 0})
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="upper right")
    for law in ENSEMBLES["settle"][1]:
        keys = [key for key in st if key[0] == law]
        if not keys:
            continue
        ax = axes.flat[k]
        k += 1
        for key in keys:
            scheme = key[1]
            d = st[key]
            for mi, (m, md) in enumerate(d["measures"].items()):
                x = np.array([run_seconds(cost, scheme, f) if cost else f
                              for f in d["fractions"]])
                y = np.array(md["error"])
                sel = y > 0
                ax.loglog(x[sel], y[sel], _STYLE[scheme] + _MARK[scheme], color=f"C{mi}",
                          ms=4, label=f"{m} ({SCHEME_NAMES[scheme]})")
                ax.axhline(md["spread"], color=f"C{mi}", lw=0.7, ls=_STYLE[scheme],
                           alpha=0.5)
                if md["fraction_above_spread"]:
                    xc = run_seconds(cost, scheme, md["fraction_above_spread"]) if cost \
                        else md["fraction_above_spread"]
                    ax.loglog([xc], [md["spread"]], "x", color=f"C{mi}", ms=10, mew=2)
        ax.set_title(f"settle, {law}: ensemble-mean dt-error ({len(SEEDS)} seeds);\n"
                     f"thin lines: seed spread, x: dt-error rises above it", fontsize=9)
        ax.set_xlabel(xlabel if cost else "dt / critical_dt", fontsize=8)
        ax.set_ylabel("relative dt-error of the mean")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    # error against dt / dtc, with failures
    ax = axes.flat[k]
    k += 1
    for pi, (name, (_, plaws, prim)) in enumerate(PROBLEMS.items()):
        for law in plaws:
            for scheme in s["schemes"]:
                sub = [r for r in rows if r["problem"] == name and r["law"] == law
                       and r["scheme"] == scheme and r.get("role") in ("sweep", "beyond")]
                pts = [(r["fraction"], r["errors"][prim]) for r in sub
                       if r["status"] == "ok" and r.get("errors", {}).get(prim, 0) > 0]
                if not pts:
                    continue
                f, y = map(np.array, zip(*pts))
                line, = ax.loglog(f, y, _STYLE[scheme] + _MARK[scheme], ms=3,
                                  label=f"{name} {law} {prim} ({scheme})")
                _, bad = _first_failure(rows, name, law, scheme)
                if bad is not None:
                    ax.loglog([bad["fraction"]], [y.max()], "x", ms=10, mew=2,
                              color=line.get_color())
    ax.axvline(AUTO_DT_FRACTION, color="k", ls=":", lw=1)
    ax.axvline(1.0, color="r", ls="-", lw=1)
    ax.axhline(LEVEL, color="k", lw=0.6, ls=":")
    ax.set_xlabel("dt / critical_dt  (x: first failed run)")
    ax.set_ylabel("relative error (primary measure)")
    ax.set_title("error against the step; where runs fail", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=5)
    # measured stability limits of persistent contacts
    if k < 9:
        ax = axes.flat[k]
        k += 1
        if thresholds:
            labels = []
            for i, t in enumerate(thresholds):
                short = "dense box" if t["scene"].startswith("dense") else "sphere on plane"
                labels.append(f"{short}, {t['law']}, e={t['restitution']}, "
                              f"mu={t['friction']}" + (f", {t['note']}" if t["note"] else ""))
                lo = t["lo"] if t["lo"] is not None else 0.1
                hi = t["hi"] if t["hi"] is not None else 16.0
                ax.plot([lo, hi], [i, i], "-", color="C3", lw=3)
                ax.plot([lo], [i], "|", color="k", ms=10)
            ax.set_yticks(range(len(labels)))
            ax.set_yticklabels(labels, fontsize=6)
            ax.set_xscale("log")
            ax.set_xlim(0.15, 20.0)
            ax.axvline(1.0, color="r", lw=1)
            ax.axvline(AUTO_DT_FRACTION, color="k", ls=":", lw=1)
            ax.set_xlabel("dt / critical_dt where instability starts (bisection, Verlet)")
            ax.set_title("measured instability vs the estimate (= 1)", fontsize=10)
            ax.grid(True, which="both", axis="x", alpha=0.3)
        else:
            ax.axis("off")
    for ax in axes.flat[k:]:
        ax.axis("off")
    for ax in axes.flat[:k]:
        # a span of less than two decades gets labelled minor ticks, which overlap
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.suptitle("hidem work-precision by scheme (solid: velocity Verlet, dashed: "
                 "symplectic Euler; star: dt=\"auto\"; dotted: 1e-3)\n" + s["reading"],
                 fontsize=10, wrap=True)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="reduced sweep (4 steps, small settling ensembles, no bisection of "
                        "the stability limits), written into the current directory unless "
                        "--out says otherwise")
    p.add_argument("--out", default=None,
                   help="folder for work_precision.* (default ./work_precision; with "
                        "--quick the current directory; bench/accuracy.py writes the "
                        "repository's docs/)")
    p.add_argument("--problems", nargs="+", choices=list(PROBLEMS) + list(ENSEMBLES),
                   default=list(PROBLEMS) + list(ENSEMBLES))
    p.add_argument("--laws", nargs="+", choices=["hertz", "linear"],
                   default=["hertz", "linear"])
    p.add_argument("--schemes", nargs="+", choices=list(SCHEMES), default=list(SCHEMES))
    p.add_argument("--no-thresholds", action="store_true",
                   help="skip the bisection of the stability limits")
    p.add_argument("--cost-n", type=int, default=100000, metavar="N",
                   help="spheres of the packing that times a step (default 10^5; 0: the "
                        "x-axis is the wall time of each run)")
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
    print(f"hidem accuracy: schemes {args.schemes}; laws {args.laws}; problems "
          f"{args.problems}", file=log)
    cost = (measure_cost(args.cost_n, args.schemes, settle=not args.quick, log=log)
            if args.cost_n else None)
    det = [p for p in args.problems if p in PROBLEMS]
    rows = sweep(det, args.laws, args.schemes,
                 QUICK_FRACTIONS if args.quick else FRACTIONS,
                 BEYOND[1::2] if args.quick else BEYOND, log=log)
    if "settle" in args.problems:
        for law in args.laws:
            for scheme in args.schemes:
                if args.quick:
                    rows += ensemble(law, scheme, QUICK_SETTLE[0], SEEDS,
                                     n=QUICK_SETTLE[1], duration=QUICK_SETTLE[2], log=log)
                else:
                    rows += ensemble(law, scheme, log=log)
    thr = None if (args.no_thresholds or args.quick) else stability_thresholds(log=log)
    guard = None if args.guard_cost is None else guard_cost(args.guard_cost, log=log)
    out = output_folder(args)
    paths = write_outputs(rows, out, thr, guard, args.quick, time.perf_counter() - t0, cost)
    print("hidem accuracy: wrote " + ", ".join(str(p) for p in paths.values()))
    # the last line: one JSON object, per problem, law and scheme the fitted order and the
    # dt at 1e-3, per ensemble observable the dt above the seed spread, the reading
    print(json.dumps(summary(rows, cost)), flush=True)
    return 0


def register_cli(register) -> None:
    """Register ``hidem accuracy`` (hidem/cli.py loads this lazily)."""
    register("accuracy", add_arguments, run_cli,
             "work-precision sweep by scheme and stability limits -> ./work_precision/")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="accuracy", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
