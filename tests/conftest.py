"""Shared fixtures of the engine tests: a seeded random generator, the closed-form
impact theory the contact-law tests compare with, a step recorder, and builders of the
standard scenes (a sphere on a plane, a box of spheres, brute-force candidate pairs).

Helpers are handed to the tests through fixtures (``dem``) rather than imported, so the
test modules need nothing on sys.path but the installed hidem.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import hidem

#: one seed for every random scene of the engine tests (reproducible failures)
SEED = 20110601


@pytest.fixture
def rng():
    """A fresh, seeded NumPy generator per test."""
    return np.random.default_rng(SEED)


# ---------------------------------------------------------------------------------------
# theory
# ---------------------------------------------------------------------------------------

def hertz_integral() -> float:
    """I = int_0^1 dx / sqrt(1 - x^(5/2)) = sqrt(pi) Gamma(7/5) / Gamma(9/10) = 1.4716...

    The half period of the Hertz oscillator m* x'' = -k x^(3/2) is delta_max / v * I
    (energy: v^2 - v(x)^2 = (4 k / 5 m*) x^(5/2)); Johnson (1985), Contact Mechanics,
    sec. 11.4; Thornton et al. (2013), Powder Technol. 233:30."""
    return math.sqrt(math.pi) * math.gamma(7.0 / 5.0) / math.gamma(9.0 / 10.0)


def hertz_impact(mstar: float, rstar: float, estar: float, v: float) -> dict:
    """Elastic Hertz impact at relative normal speed v (Johnson 1985, eq. 11.22-11.24):

    delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)
    F_max     = 4/3 E* sqrt(R*) delta_max^(3/2)
    t_c       = 2 I delta_max / v = 2.9432 delta_max / v
              = 2.9432 (15/16)^(2/5) (m*^2 / (R* E*^2 v))^(1/5) = 2.868 (...)^(1/5)
    """
    dmax = (15.0 * mstar * v * v / (16.0 * estar * math.sqrt(rstar))) ** 0.4
    fmax = 4.0 / 3.0 * estar * math.sqrt(rstar) * dmax ** 1.5
    tc = 2.0 * hertz_integral() * dmax / v
    return {"delta_max": dmax, "force_max": fmax, "duration": tc}


def linear_zeta(e: float) -> float:
    """Damping ratio of the linear spring-dashpot clipped at F_n >= 0 that gives
    restitution e: the force vanishes where the dashpot cancels the spring and the
    spheres coast apart at that speed, so (Schwager & Poeschel 2007, Granular Matter
    9:465) e = exp(-2 zeta arccos(zeta) / sqrt(1 - zeta^2)) for zeta < 1, with arccosh
    and sqrt(zeta^2 - 1) above 1. Solved here by bisection, independently of the core."""
    if e >= 1.0:
        return 0.0

    def log_e(z):
        if abs(1.0 - z) < 1e-9:
            return -2.0 * z
        if z < 1.0:
            return -2.0 * z * math.acos(z) / math.sqrt(1.0 - z * z)
        return -2.0 * z * math.acosh(z) / math.sqrt(z * z - 1.0)

    lo, hi = 0.0, 1.0
    while log_e(hi) > math.log(e):
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if log_e(mid) > math.log(e) else (lo, mid)
    return 0.5 * (lo + hi)


def linear_impact(mstar: float, kn: float, e: float, v: float) -> dict:
    """Linear spring-dashpot impact, the force clipped at F_n >= 0 (Cundall & Strack
    1979; the damping of hidem_materials, zeta = linear_zeta(e), zeta < 1 here):

    omega_0 = sqrt(kn / m*), omega_d = omega_0 sqrt(1 - zeta^2); the force vanishes at
    phase phi = omega_d t = 2 arccos(zeta) (where x'' = 0 of the damped oscillation), the
    spheres then coast apart at e v with the overlap (v / omega_d) e^(-zeta omega_0 t)
    sin(phi) left, so the overlap lasts t_c = (phi + sin(phi)) / omega_d (pi / omega_d for
    e = 1); force_duration = phi / omega_d; for e = 1: delta_max = v / omega_0,
    F_max = kn delta_max."""
    w0 = math.sqrt(kn / mstar)
    zeta = linear_zeta(e)
    if zeta >= 1.0:
        raise ValueError(f"e = {e}: zeta = {zeta} >= 1, the formulas here are for zeta < 1")
    wd = w0 * math.sqrt(1.0 - zeta * zeta)
    phi = 2.0 * math.acos(zeta)
    return {"duration": (phi + math.sin(phi)) / wd, "force_duration": phi / wd,
            "delta_max": v / w0, "force_max": kn * v / w0, "zeta": zeta}


def sphere_mass(r: float, rho: float) -> float:
    return 4.0 / 3.0 * math.pi * r ** 3 * rho


def estar_pair(e1: float, nu1: float, e2: float | None = None, nu2: float | None = None):
    """1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2; a rigid partner when e2 is None."""
    inv = (1.0 - nu1 ** 2) / e1
    if e2 is not None:
        inv += (1.0 - nu2 ** 2) / e2
    return 1.0 / inv


# ---------------------------------------------------------------------------------------
# recording a run step by step
# ---------------------------------------------------------------------------------------

class Recorder:
    """Calls ``fn(sim)`` after every step (an observer with every=1) and keeps the rows
    it returns; ``array()`` stacks them. The first row is taken before the run."""

    def __init__(self, sim, fn, every: int = 1):
        self.sim = sim
        self.fn = fn
        self.rows = [fn(sim)]
        self.obs = sim.attach(lambda s: self.rows.append(fn(s)), every=every)

    def array(self) -> np.ndarray:
        return np.array(self.rows, dtype=float)

    def detach(self):
        self.sim.detach(self.obs)


def crossings(t: np.ndarray, y: np.ndarray) -> tuple:
    """First upward and the following downward zero crossing of y(t), linearly
    interpolated between the samples (the contact start and end from the overlap)."""
    pos = y > 0
    if not pos.any():
        raise AssertionError("no contact was recorded")
    i0 = int(np.argmax(pos))
    after = np.flatnonzero(~pos[i0:])
    if len(after) == 0:
        raise AssertionError("the contact did not end within the run")
    i1 = i0 + int(after[0])
    if i0 == 0:
        raise AssertionError("the run started in contact")

    def cut(a, b):
        return t[a] + (0.0 - y[a]) * (t[b] - t[a]) / (y[b] - y[a])

    return cut(i0 - 1, i0), cut(i1 - 1, i1), i0, i1


# ---------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------

def sphere_on_plane(law: str, material: hidem.Material, radius: float, gravity: float,
                    velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
                    dt_fraction: float = 0.05):
    """One sphere resting at its static overlap on the rigid plane z = 0 under gravity
    (so it does not bounce), with the given velocities. dt = dt_fraction * critical_dt.
    Returns (sim, static overlap)."""
    m = sphere_mass(radius, material.density)
    if law == "hertz":
        es = estar_pair(material.young, material.poisson)
        d = (m * gravity / (4.0 / 3.0 * es * math.sqrt(radius))) ** (2.0 / 3.0)
    else:
        d = m * gravity / material.kn
    sim = hidem.Simulation(law=law, dt=1.0, gravity=(0.0, 0.0, -gravity))
    k = sim.add_material(material)
    sim.add_wall(hidem.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
    sim.add_particles([[0.0, 0.0, radius - d]], radius, material=k,
                      velocities=[velocity], angular_velocities=[angular_velocity])
    sim.dt = dt_fraction * sim.critical_dt
    return sim, d


def polydisperse_box(rng, n: int, rmin: float, ratio: float, fraction: float = 0.2):
    """n spheres with radii log-uniform in [rmin, ratio * rmin], placed at random (RSA,
    hidem.packing.random_box) in a cube sized for the solid fraction given.
    Returns (positions, radii, lo, hi)."""
    r = rmin * np.exp(rng.uniform(0.0, math.log(ratio), n))
    side = max((sphere_mass(1.0, 1.0) * float(np.sum(r ** 3)) / fraction) ** (1.0 / 3.0),
               6.0 * float(r.max()))
    lo, hi = np.zeros(3), np.full(3, side)
    pos, rad = hidem.packing.random_box(n, r, lo, hi, rng=rng)
    return pos, rad, lo, hi


def wall_gaps(walls, pos: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(n, nwall) gaps |surface distance| between spheres and Plane / Cylinder walls,
    computed here independently of the core (negative = overlap)."""
    out = np.empty((len(pos), len(walls)))
    for w, wall in enumerate(walls):
        if isinstance(wall, hidem.Plane):
            out[:, w] = (pos - wall.point) @ wall.normal - r
        elif isinstance(wall, hidem.Cylinder):
            rel = pos - wall.point
            s = rel @ wall.axis
            rho = np.linalg.norm(rel - s[:, None] * wall.axis, axis=1)
            g = (wall.radius - rho - r) if wall.inside else (rho - wall.radius - r)
            if wall.half_length > 0:
                g = np.where(np.abs(s) > wall.half_length, np.inf, g)
            out[:, w] = g
        else:
            raise NotImplementedError(type(wall))
    return out


def brute_candidates(pos: np.ndarray, r: np.ndarray, skin: float, walls=()) -> set:
    """The candidate set by an O(N^2) search: particle pairs (i, j), i < j, with gap
    |x_i - x_j| - r_i - r_j < skin, and (i, -(w+1)) for sphere-wall gaps < skin."""
    d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
    gap = d - r[:, None] - r[None, :]
    i, j = np.nonzero(np.triu(gap < skin, 1))
    out = set(zip(i.tolist(), j.tolist()))
    if len(walls):
        gw = wall_gaps(walls, pos, r)
        for i, w in zip(*np.nonzero(gw < skin)):
            out.add((int(i), -(int(w) + 1)))
    return out


def touching(pos: np.ndarray, r: np.ndarray, walls=()) -> set:
    """Pairs and sphere-wall contacts that overlap now (gap < 0)."""
    return brute_candidates(pos, r, 0.0, walls)


def card_set(sim) -> set:
    """The card list as a set of (owner, partner); asserts it has no duplicates."""
    ij, _ = sim.cards()
    s = set(map(tuple, ij.tolist()))
    assert len(s) == len(ij), "the card list holds duplicate pairs"
    return s


def sorted_cards(sim):
    """The cards (ij, history) in (owner, partner) order, so that two runs whose cards
    were made or stored in another order can be compared entry by entry."""
    ij, hist = sim.cards()
    k = np.lexsort((ij[:, 1], ij[:, 0]))
    return ij[k], hist[k]


@pytest.fixture
def dem():
    """The helpers above, as one namespace."""
    return SimpleNamespace(
        hertz_integral=hertz_integral, hertz_impact=hertz_impact,
        linear_impact=linear_impact, linear_zeta=linear_zeta, sphere_mass=sphere_mass,
        estar_pair=estar_pair,
        Recorder=Recorder, crossings=crossings, sphere_on_plane=sphere_on_plane,
        polydisperse_box=polydisperse_box, wall_gaps=wall_gaps,
        brute_candidates=brute_candidates, touching=touching, card_set=card_set,
        sorted_cards=sorted_cards,
        SEED=SEED,
    )
