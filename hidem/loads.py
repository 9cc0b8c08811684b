"""External pressure loads: a detonation's pressure pulse on chosen particles
(docs/loads.md).

Each loaded particle k is pushed along its own fixed unit direction n_k by the pulse
acting on its own area A_k: F_k(t) = P(t) A_k n_k [N], with

    P(t) = P0 xi (exp(-alpha tau) - exp(-beta tau)),  tau = t - t0 >= 0 (0 before t0),

xi = 1 / (exp(-alpha t*) - exp(-beta t*)) chosen so that the peak, at
t* = ln(beta / alpha) / (beta - alpha), is P0. The core evaluates the pulse at every
force phase (fortran/hidem_loads.f90), so a Python run and the standalone program give
the same bits, and books the load's work in the ledger's ``external`` entry.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from . import _checks as chk
from . import _core
from .errors import call_core

__all__ = ["add_pressure_load", "pressure_load", "pulse_pressure", "peak_time",
           "pulse_xi", "borehole_lining"]


def peak_time(alpha: float, beta: float) -> float:
    """Time after the start at which the pulse peaks, ln(beta/alpha)/(beta - alpha) [s],
    for rates 0 < alpha < beta [1/s]."""
    _check_rates(alpha, beta)
    return math.log(beta / alpha) / (beta - alpha)


def pulse_xi(alpha: float, beta: float) -> float:
    """The pulse's normalisation xi = 1 / (exp(-alpha t*) - exp(-beta t*)) (the peak is
    P0)."""
    ts = peak_time(alpha, beta)
    return 1.0 / (math.exp(-alpha * ts) - math.exp(-beta * ts))


def _check_rates(alpha, beta):
    alpha = chk.real("alpha", alpha, lo=0.0, lo_open=True, unit="1/s")
    beta = chk.real("beta", beta, lo=0.0, lo_open=True, unit="1/s")
    if not alpha < beta:
        raise ValueError(f"alpha = {alpha!r} 1/s must be < beta = {beta!r} 1/s (alpha is "
                         f"the slow decay, beta the fast rise)")
    return alpha, beta


def add_pressure_load(sim, ids, directions, areas, P0: float, alpha: float, beta: float,
                      t0: Optional[float] = None) -> int:
    """Load particles ids (m,) of sim with the pressure pulse: each is pushed along
    directions (m, 3) (normalised here; e.g. the outward normal of a borehole's wall)
    with the pressure acting on areas (m,) [m^2]; the pulse has peak P0 [Pa], decay and
    rise rates 0 < alpha < beta [1/s] and starts at t0 [s] (default: the simulation's
    time now). Returns m. One load per simulation. Refused (nothing changed) with
    ValueError for a bad value or index, a particle twice, a zero direction; with
    HidemError for a second load. A particle whose motion is prescribed carries none."""
    P0 = chk.real("P0", P0, lo=0.0, lo_open=True, unit="Pa")
    alpha, beta = _check_rates(alpha, beta)
    t0 = sim.time if t0 is None else chk.real("t0", t0, unit="s")
    n = sim.n
    i = chk.int_array("ids", ids, lo=0, hi=max(n - 1, 0)).ravel()
    if n == 0 or i.size == 0:
        raise ValueError("ids must name at least one particle (there are "
                         f"{n} particles)")
    u, first, cnt = np.unique(i, return_index=True, return_counts=True)
    if (cnt > 1).any():
        k = int(np.sort(first[cnt > 1])[0])
        raise ValueError(f"ids[{k}] = {int(i[k])}: a particle is loaded twice")
    d = chk.real_array("directions", directions)
    if d.shape != (i.size, 3):
        raise ValueError(f"directions must have shape ({i.size}, 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=1) if d.size else np.zeros(0)
    bad = np.flatnonzero(~(np.isfinite(norm) & (norm > 0)))
    if bad.size:
        raise ValueError(f"directions[{int(bad[0])}] = {d[bad[0]].tolist()} must be finite "
                         f"and not zero")
    a = chk.real_array("areas", areas).ravel()
    if a.shape != (i.size,):
        raise ValueError(f"areas must have shape ({i.size},), got {a.shape}")
    bad = np.flatnonzero(~(np.isfinite(a) & (a > 0)))
    if bad.size:
        raise ValueError(f"areas[{int(bad[0])}] = {float(a[bad[0]])!r} m^2 must be finite "
                         f"and > 0")
    call_core(_core.hd_set_pressure_load, sim.handle, np.ascontiguousarray(i + 1,
              dtype=np.int32), np.ascontiguousarray(d.T), np.ascontiguousarray(a),
              P0, alpha, beta, t0)
    # kept for hidem.io.program.write_program_input (the program's load file: the core
    # normalises the directions as given, so the program must get them as given)
    sim._load_request = (i.copy(), np.array(d, dtype=np.float64), a.copy(), P0, alpha,
                         beta, t0)
    return int(i.size)


def pressure_load(sim) -> Optional[dict]:
    """The pressure load as the core holds it, or None: ids (m,), directions (m, 3)
    (unit), areas (m,) [m^2], force (m, 3) [N] of the last force phase, P0 [Pa],
    alpha, beta [1/s], t0 [s], xi, peak_time [s] (after t0)."""
    n, par = call_core(_core.hd_pressure_load_info, sim.handle)
    if int(n) == 0:
        return None
    ids, d, a, f = call_core(_core.hd_pressure_load_get, sim.handle, int(n))
    return {"ids": ids.astype(np.int64) - 1, "directions": d.T.copy(), "areas": a.copy(),
            "force": f.T.copy(), "P0": float(par[0]), "alpha": float(par[1]),
            "beta": float(par[2]), "t0": float(par[3]), "xi": float(par[4]),
            "peak_time": peak_time(float(par[1]), float(par[2]))}


def pulse_pressure(sim, t) -> np.ndarray:
    """The core's pulse P(t) [Pa] at times t [s] (array-like; zeros without a load)."""
    tt = np.ascontiguousarray(np.atleast_1d(chk.real_array("t", t)).ravel())
    return call_core(_core.hd_load_pressure, sim.handle, tt)


def borehole_lining(positions, radii, origin, axis, hole_radius: float,
                    shell: Optional[float] = None):
    """The lining of a cylindrical borehole (axis through origin along axis, radius
    hole_radius [m]) in a packing: the particles whose surface lies within shell [m]
    (default: the mean diameter) of the hole's wall. Returns (ids, directions, areas):
    directions radially outward from the axis; areas the share of the hole's wall each
    lining particle carries, the wall's area within the particles' span along the axis
    divided among them in proportion to r^2 (so that sum(areas) is the loaded wall's
    area and P A is the pressure's resultant on it)."""
    x = chk.real_array("positions", positions)
    r = chk.real_array("radii", radii).ravel()
    o = chk.real_array("origin", origin).ravel()
    ax = chk.real_array("axis", axis).ravel()
    ax = ax / np.linalg.norm(ax)
    hole_radius = chk.real("hole_radius", hole_radius, lo=0.0, lo_open=True, unit="m")
    if shell is None:
        shell = 2.0 * float(np.mean(r))
    rel = x - o
    along = rel @ ax
    radial = rel - np.outer(along, ax)
    rho = np.linalg.norm(radial, axis=1)
    ids = np.flatnonzero(rho - r - hole_radius <= shell)
    if ids.size == 0:
        raise ValueError("no particle lies within the lining shell of the borehole")
    dirs = radial[ids] / np.maximum(rho[ids], 1e-300)[:, None]
    span = float(along[ids].max() - along[ids].min() + 2 * r[ids].mean())
    wall = 2.0 * math.pi * hole_radius * span
    w = r[ids] ** 2
    return ids, dirs, wall * w / w.sum()
