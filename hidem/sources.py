"""Driven regions (issue 20): regions of space in which the velocity of every particle
whose centre lies inside is imposed (HiDEM's sources and sinks of material: a ridge
driven outwards, a subduction zone driven inwards). See docs/sources.md.

Regions: :class:`Box`, :class:`Cylinder`, :class:`Cap` (a spherical cap of a shell),
:class:`Band` (a band about a great circle of a shell, optionally only an arc of it).
Fields: a constant velocity (3,) [m/s], :class:`Radial` (speed [m/s] away from a
centre, negative: towards it), or a callable ``f(t)`` of the simulated time [s] that
returns either; a callable is evaluated before every chunk of a run (so the field is
piecewise constant in time, over chunks; ``Simulation.run(chunk=...)`` sets their
length).

The core (fortran/hidem_sources.f90) owns the regions: ``Simulation.add_driven_region``
checks here, then hands them over; the standalone program reads them from ``&driven``
groups (hidem.io.namelist), a checkpoint carries them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Sequence, Union

import numpy as np

from . import _checks as chk
from . import _core
from .errors import call_core

__all__ = ["Box", "Cylinder", "Cap", "Band", "Radial", "DrivenRegion", "SHAPES",
           "FIELDS", "add_driven_region", "driven_mask", "driven_regions",
           "namelist_groups", "before_chunk", "resync", "Sink", "Source", "add_sink",
           "add_source", "exchange_report", "SIZES", "MAX_SIZES", "SizeDistribution",
           "size_distribution", "exchange_namelist_groups"]

#: region shapes and their core codes
SHAPES = {"box": 1, "cylinder": 2, "cap": 3, "band": 4}
#: velocity fields and their core codes
FIELDS = {"constant": 1, "radial": 2}
#: geometry values per region in the core (hidem_sources n_geo)
N_GEO = 13


def _vec(name: str, v) -> np.ndarray:
    a = np.asarray(chk.real_array(name, v), dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {np.shape(v)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} = {a.tolist()} is not finite")
    return a


def _axis(name: str, v) -> np.ndarray:
    a = _vec(name, v)
    if not np.linalg.norm(a) > 0:
        raise ValueError(f"{name} = {a.tolist()} must be a nonzero vector")
    return a


def _pos(name: str, v, unit: str = "m") -> float:
    return chk.real(name, v, lo=0, lo_open=True, unit=unit)


class _Region:
    """Common part of the region shapes."""

    kind = ""

    def geometry(self) -> np.ndarray:
        """The core's geometry vector (13,) (hidem_sources driven_type)."""
        raise NotImplementedError

    def depth(self, x) -> np.ndarray:
        """Signed depth [m] of points x (m, 3) inside the region: >= 0 inside (boundary
        included), < 0 outside (minus it at most the distance to the region); the
        formula of the core (hidem_sources driven_depth), in NumPy."""
        g = self.geometry()
        x = np.atleast_2d(np.asarray(x, dtype=float))
        code = SHAPES[self.kind]
        if code == 1:
            return np.minimum((x - g[0:3]).min(axis=1), (g[3:6] - x).min(axis=1))
        c, a = g[0:3], g[3:6] / np.linalg.norm(g[3:6])
        r = x - c
        if code == 2:
            ax = r @ a
            rho = np.linalg.norm(r - ax[:, None] * a, axis=1)
            return np.minimum(g[6] - rho, g[7] - np.abs(ax))
        rr = np.linalg.norm(r, axis=1)
        s = np.minimum(rr - (g[7] - g[8]), g[7] - rr)

        def angular(l, dang):
            return np.where(dang >= 0.5 * math.pi, l,
                            np.where(dang <= -0.5 * math.pi, -l, l * np.sin(dang)))
        with np.errstate(invalid="ignore", divide="ignore"):
            if code == 3:
                phi = np.arccos(np.clip((r @ a) / rr, -1, 1))
                s = np.where(rr > 0, np.minimum(s, angular(rr, g[6] - phi)), s)
                return s
            ax = r @ a
            s = np.minimum(s, 0.5 * g[6] - np.abs(ax))
            if g[12] < math.pi:
                al = g[9:12] - (g[9:12] @ a) * a
                al = al / np.linalg.norm(al)
                q = r - ax[:, None] * a
                rho = np.linalg.norm(q, axis=1)
                psi = np.arccos(np.clip((q @ al) / rho, -1, 1))
                s = np.where(rho > 0, np.minimum(s, angular(rho, g[12] - psi)),
                             np.minimum(s, 0.0))
            return s

    def contains(self, x) -> np.ndarray:
        """True where the points x (m, 3) [m] lie in the region."""
        return self.depth(x) >= 0

    def sample(self, m: int = 4096, rng=0) -> np.ndarray:
        """Points [m] inside the region (uniform in its bounding box, rejected outside),
        for checks: those of m draws, or, when fewer than 16 of them fall inside (a thin
        band on a large sphere fills ~1e-4 of its box), of further batches of m up to
        2^20 draws."""
        return _sample_draws(self, m, rng)[0]

    def volume(self, m: int = 8192) -> float:
        """The region's volume [m^3], estimated from ``sample``'s draws."""
        pts, draws = _sample_draws(self, m, 0)
        lo, hi = self.bounds()
        return float(np.prod(hi - lo)) * len(pts) / draws

    def bounds(self):
        """An axis-aligned box (lo, hi) [m] holding the region."""
        raise NotImplementedError

    def namelist_items(self) -> list:
        """The region's keys of the program's &driven group."""
        raise NotImplementedError


def _sample_draws(region: _Region, m: int, rng):
    """(points inside region, draws made): see _Region.sample."""
    lo, hi = region.bounds()
    gen = np.random.default_rng(rng)
    pts, draws = [], 0
    while True:
        p = lo + (hi - lo) * gen.random((m, 3))
        draws += m
        pts.append(p[region.contains(p)])
        if sum(len(q) for q in pts) >= 16 or draws >= 2 ** 20:
            break
    return np.concatenate(pts), draws


class Box(_Region):
    """An axis-aligned box lo <= x <= hi [m] (each axis hi > lo)."""

    kind = "box"

    def __init__(self, lo: Sequence[float], hi: Sequence[float]):
        self.lo = _vec("lo", lo)
        self.hi = _vec("hi", hi)
        if not (self.hi > self.lo).all():
            raise ValueError(f"Box: hi = {self.hi.tolist()} must be > lo = "
                             f"{self.lo.tolist()} on every axis (zero or negative size)")

    def geometry(self):
        g = np.zeros(N_GEO)
        g[0:3], g[3:6] = self.lo, self.hi
        return g

    def bounds(self):
        return self.lo.copy(), self.hi.copy()

    def namelist_items(self):
        return [("lo", self.lo.tolist()), ("hi", self.hi.tolist())]


class Cylinder(_Region):
    """A solid cylinder: centre [m], axis (any length), radius [m], half_length [m]
    (along the axis on either side of the centre)."""

    kind = "cylinder"

    def __init__(self, center, axis, radius: float, half_length: float):
        self.center = _vec("center", center)
        self.axis = _axis("axis", axis)
        self.radius = _pos("radius", radius)
        self.half_length = _pos("half_length", half_length)

    def geometry(self):
        g = np.zeros(N_GEO)
        g[0:3], g[3:6], g[6], g[7] = self.center, self.axis, self.radius, self.half_length
        return g

    def bounds(self):
        e = self.radius + self.half_length
        return self.center - e, self.center + e

    def namelist_items(self):
        return [("origin", self.center.tolist()), ("axis", self.axis.tolist()),
                ("radius", self.radius), ("half_length", self.half_length)]


class Cap(_Region):
    """A spherical cap of a shell about the sphere centre [m]: the points within
    half_angle [rad] of the axis direction and between outer_radius - depth and
    outer_radius [m] from the centre (0 < depth <= outer_radius, 0 < half_angle <= pi)."""

    kind = "cap"

    def __init__(self, center, axis, half_angle: float, outer_radius: float, depth: float):
        self.center = _vec("center", center)
        self.axis = _axis("axis", axis)
        self.half_angle = chk.real("half_angle", half_angle, lo=0, lo_open=True, hi=math.pi,
                                   unit="rad")
        self.outer_radius = _pos("outer_radius", outer_radius)
        self.depth_ = _pos("depth", depth)
        if self.depth_ > self.outer_radius:
            raise ValueError(f"Cap: depth = {depth!r} m must be <= outer_radius = "
                             f"{outer_radius!r} m (deeper than the shell's centre)")

    def geometry(self):
        g = np.zeros(N_GEO)
        g[0:3], g[3:6] = self.center, self.axis
        g[6], g[7], g[8] = self.half_angle, self.outer_radius, self.depth_
        return g

    def bounds(self):
        return self.center - self.outer_radius, self.center + self.outer_radius

    def namelist_items(self):
        return [("origin", self.center.tolist()), ("axis", self.axis.tolist()),
                ("half_angle", self.half_angle), ("outer_radius", self.outer_radius),
                ("depth", self.depth_)]


class Band(_Region):
    """A band about a great circle of a shell: centre [m] of the sphere, normal of the
    circle's plane, the points with |normal . (x - centre)| <= width / 2 [m] and between
    outer_radius - depth and outer_radius [m] from the centre. With half_arc < pi [rad]
    only the arc within half_arc of the direction ``along`` (in the plane) — a
    line-shaped band of length 2 half_arc outer_radius. 0 < width <= 2 outer_radius."""

    kind = "band"

    def __init__(self, center, normal, width: float, outer_radius: float, depth: float,
                 along=None, half_arc: float = math.pi):
        self.center = _vec("center", center)
        self.normal = _axis("normal", normal)
        self.width = _pos("width", width)
        self.outer_radius = _pos("outer_radius", outer_radius)
        self.depth_ = _pos("depth", depth)
        if self.depth_ > self.outer_radius:
            raise ValueError(f"Band: depth = {depth!r} m must be <= outer_radius = "
                             f"{outer_radius!r} m (deeper than the shell's centre)")
        if self.width > 2 * self.outer_radius:
            raise ValueError(f"Band: width = {width!r} m is wider than the shell "
                             f"(2 outer_radius = {2 * self.outer_radius!r} m)")
        self.half_arc = chk.real("half_arc", half_arc, lo=0, lo_open=True, unit="rad")
        if along is None:
            along = np.zeros(3)
            if self.half_arc < math.pi:
                raise ValueError("Band: half_arc < pi needs along (the direction in the "
                                 "circle's plane the arc is centred on)")
        self.along = _vec("along", along)
        if self.half_arc < math.pi:
            n = self.normal / np.linalg.norm(self.normal)
            t = self.along - (self.along @ n) * n
            if not np.linalg.norm(t) > 1e-12 * np.linalg.norm(self.along):
                raise ValueError(f"Band: along = {self.along.tolist()} must not be parallel "
                                 f"to normal = {self.normal.tolist()}")

    def geometry(self):
        g = np.zeros(N_GEO)
        g[0:3], g[3:6] = self.center, self.normal
        g[6], g[7], g[8] = self.width, self.outer_radius, self.depth_
        g[9:12], g[12] = self.along, self.half_arc
        return g

    def bounds(self):
        return self.center - self.outer_radius, self.center + self.outer_radius

    def namelist_items(self):
        return [("origin", self.center.tolist()), ("axis", self.normal.tolist()),
                ("width", self.width), ("outer_radius", self.outer_radius),
                ("depth", self.depth_), ("along", self.along.tolist()),
                ("half_arc", self.half_arc)]


@dataclass(frozen=True)
class Radial:
    """A radial field: speed [m/s] away from center [m] (negative: towards it). center
    None: the region's centre (Cap, Band, Cylinder), required for a Box."""

    speed: float
    center: Optional[Sequence[float]] = None


def _field(region: _Region, v):
    """(mode, vel(3), speed, vc(3)) of a field value, checked."""
    if isinstance(v, Radial):
        sp = chk.real("Radial.speed", v.speed, unit="m/s")
        if v.center is None:
            if isinstance(region, Box):
                raise ValueError("Radial(center=None) on a Box: give the centre of the field")
            c = region.center
        else:
            c = _vec("Radial.center", v.center)
        return 2, np.zeros(3), sp, np.asarray(c, dtype=float)
    try:
        vel = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"velocity = {v!r} must be a 3-vector [m/s], a Radial or a "
                         f"callable of time returning one") from None
    if vel.shape != (3,):
        raise ValueError(f"velocity must be a 3-vector [m/s], got shape {vel.shape}")
    if not np.isfinite(vel).all():
        raise ValueError(f"velocity = {vel.tolist()} m/s is not finite")
    return 1, vel, 0.0, np.zeros(3)


class DrivenRegion:
    """A driven region of a Simulation (returned by ``add_driven_region``): the region,
    its velocity field (a value or a callable of time) and its edge [m]."""

    def __init__(self, sim, index: int, region: _Region, velocity, edge: float):
        self.sim = sim
        self.index = index          # 0-based
        self.region = region
        self.velocity = velocity
        self.edge = edge

    def set_velocity(self, velocity) -> None:
        """A new field (value or callable), in effect from the start of the next run
        (or chunk). Checked first; refused with nothing changed."""
        mode, vel, sp, vc = _field(self.region, velocity(self.sim.time)
                                   if callable(velocity) else velocity)
        call_core(_core.hd_set_driven_velocity, self.sim.handle, self.index + 1, mode,
                  vel, sp, vc)
        self.velocity = velocity

    def field_now(self) -> dict:
        """The field as the core holds it: {"kind", "velocity" [m/s], "speed" [m/s],
        "center" [m]}."""
        info = call_core(_core.hd_driven_info, self.sim.handle, self.index + 1)
        nd, shape, g, mode, vel, sp, vc, edge = info
        return {"kind": "constant" if mode == 1 else "radial", "velocity": np.array(vel),
                "speed": float(sp), "center": np.array(vc)}


def add_driven_region(sim, region: _Region, velocity, edge: float = 0.0) -> DrivenRegion:
    """Add a driven region to ``sim`` (Simulation.add_driven_region calls this; see
    there). Checks: the region's type, the field (finite), edge finite and >= 0 [m] and
    no larger than the region, and that the region is not wholly behind a wall."""
    if not isinstance(region, _Region):
        raise ValueError(f"region = {region!r} must be a hidem.sources Box, Cylinder, Cap "
                         f"or Band")
    edge = chk.real("edge", edge, lo=0, unit="m")
    value = velocity(sim.time) if callable(velocity) else velocity
    mode, vel, sp, vc = _field(region, value)
    pts = region.sample(8192)
    if len(pts) == 0:
        raise ValueError(f"the {region.kind} region is too thin to hold a point of a "
                         f"sample of its bounding box (zero size?)")
    if edge > 0 and not (region.depth(pts) > edge).any():
        raise ValueError(f"edge = {edge!r} m is deeper than the {region.kind} region "
                         f"(no point of it lies that far inside)")
    _check_walls(sim, region, pts)
    k = call_core(_core.hd_add_driven, sim.handle, SHAPES[region.kind], region.geometry(),
                  mode, vel, sp, vc, edge)
    d = DrivenRegion(sim, int(k) - 1, region, velocity, edge)
    sim._driven.append(d)
    return d


def _behind(ws: dict, pts: np.ndarray) -> np.ndarray:
    """True for the points on a wall's solid side (planes, spheres, cylinders; a polygon
    is finite and leaves every point free)."""
    kind = ws["kind"]
    p = np.asarray(ws["point"], dtype=float)
    n = np.asarray(ws["normal"], dtype=float)
    if kind == "plane":
        return (pts - p) @ n < 0
    if kind == "sphere":
        d = np.linalg.norm(pts - p, axis=1)
        return d > ws["radius"] if ws["inside"] else d < ws["radius"]
    if kind == "cylinder":
        r = pts - p
        rho = np.linalg.norm(r - np.outer(r @ n, n), axis=1)
        return rho > ws["radius"] if ws["inside"] else rho < ws["radius"]
    return np.zeros(len(pts), dtype=bool)


def _check_walls(sim, region: _Region, pts: np.ndarray) -> None:
    """Refuse a region whose every sample point lies behind some wall (inside its
    solid, or outside a container): no particle can ever be in it."""
    if sim.n_walls == 0:
        return
    free = np.ones(len(pts), dtype=bool)
    for iw in range(sim.n_walls):
        free &= ~_behind(sim.wall_state(iw), pts)
    if not free.any():
        raise ValueError(f"the {region.kind} region lies wholly outside the space the "
                         f"walls leave to the particles: no particle can enter it")


def driven_mask(sim) -> np.ndarray:
    """True for the particles (n,) a driven region moves now (in the user's order)."""
    return call_core(_core.hd_get_integer, sim.handle, 3, sim.n) == 2


def driven_regions(sim) -> list:
    """The core's driven regions as dicts (kind, geometry, field, edge): also after a
    restart from a checkpoint, where the Python objects are not carried."""
    out = []
    nd = call_core(_core.hd_driven_info, sim.handle, 0)[0]
    inv = {v: k for k, v in SHAPES.items()}
    for k in range(1, int(nd) + 1):
        _, shape, g, mode, vel, sp, vc, edge = call_core(_core.hd_driven_info, sim.handle, k)
        out.append({"kind": inv.get(int(shape), "?"), "geometry": np.array(g),
                    "field": "constant" if mode == 1 else "radial",
                    "velocity": np.array(vel), "speed": float(sp), "center": np.array(vc),
                    "edge": float(edge)})
    return out


def _region_from_core(shape: int, g) -> _Region:
    g = np.asarray(g, dtype=float)
    if shape == 1:
        return Box(g[0:3], g[3:6])
    if shape == 2:
        return Cylinder(g[0:3], g[3:6], g[6], g[7])
    if shape == 3:
        return Cap(g[0:3], g[3:6], g[6], g[7], g[8])
    return Band(g[0:3], g[3:6], g[6], g[7], g[8], along=g[9:12], half_arc=g[12])


def resync(sim) -> None:
    """Rebuild ``sim``'s DrivenRegion objects from the core (after a restart from a
    checkpoint: the fields come back as the values they had; a callable is not in the
    file and must be set again with ``set_velocity``)."""
    sim._driven = []
    for k, d in enumerate(driven_regions(sim)):
        shape = SHAPES[d["kind"]]
        region = _region_from_core(shape, d["geometry"])
        v = d["velocity"] if d["field"] == "constant" else Radial(d["speed"], d["center"])
        sim._driven.append(DrivenRegion(sim, k, region, v, d["edge"]))


# ---- sinks and sources -------------------------------------------------------------

class Sink:
    """A sink of a Simulation (returned by ``add_sink``): particles whose centre enters
    its region are removed (at the next step's candidate rebuild, which the core asks
    for as soon as one is inside), their cards with them; the others keep their ids."""

    def __init__(self, sim, index: int, region: _Region, recycle_to):
        self.sim = sim
        self.index = index
        self.region = region
        self.recycle_to = recycle_to

    def report(self) -> dict:
        """{"removed": particles, "removed_mass": kg} so far."""
        nk, v = call_core(_core.hd_exchange_report, self.sim.handle, 1, self.index + 1)
        return {"removed": int(v[0]), "removed_mass": float(v[1])}


class Source:
    """A source of a Simulation (returned by ``add_source``)."""

    def __init__(self, sim, index: int, region: _Region, mode: str):
        self.sim = sim
        self.index = index
        self.region = region
        self.mode = mode

    def report(self) -> dict:
        """{"inserted": particles, "inserted_mass": kg, "target": what it owes by now (kg
        for a rate, particles for a count; recycled mass included), "shortfall": target
        less what was inserted (kg or particles; a place not found is carried, never
        overlapped in), "failed_attempts", "recycled_mass": kg}."""
        nk, v = call_core(_core.hd_exchange_report, self.sim.handle, 2, self.index + 1)
        done = float(v[1]) if self.mode == "rate" else float(v[0])
        return {"inserted": int(v[0]), "inserted_mass": float(v[1]), "target": float(v[2]),
                "shortfall": float(v[2]) - done, "failed_attempts": int(v[3]),
                "recycled_mass": float(v[4])}


def _covered(a: _Region, b: _Region, m: int = 4096) -> float:
    """Fraction of region a's sample points that lie in region b."""
    pts = a.sample(m)
    return float(b.contains(pts).mean()) if len(pts) else 0.0


def add_sink(sim, region: _Region, recycle_to: Optional[Source] = None) -> Sink:
    """See Simulation.add_sink."""
    if not isinstance(region, _Region):
        raise ValueError(f"region = {region!r} must be a hidem.sources Box, Cylinder, Cap "
                         f"or Band")
    if recycle_to is not None and not (isinstance(recycle_to, Source)
                                       and recycle_to.sim is sim):
        raise ValueError(f"recycle_to = {recycle_to!r} must be a Source of this simulation")
    if recycle_to is not None and recycle_to.mode != "rate":
        raise ValueError("recycle_to needs a source with a rate (kg/s; rate=0 is not "
                         "allowed: give a small rate) to hand the removed mass to")
    pts = region.sample(8192)
    if len(pts) == 0:
        raise ValueError(f"the {region.kind} sink is too thin to hold a point of a "
                         f"sample of its bounding box (zero size?)")
    _check_walls(sim, region, pts)
    for src in sim._sources:
        f = _covered(src.region, region)
        if f > 0.5:
            raise ValueError(f"the sink covers {100 * f:.0f} % of source {src.index}'s "
                             f"region: what it inserts would be removed at once")
    k = call_core(_core.hd_add_sink, sim.handle, SHAPES[region.kind], region.geometry(),
                  0 if recycle_to is None else recycle_to.index + 1)
    sk = Sink(sim, int(k) - 1, region, recycle_to)
    sim._sinks.append(sk)
    return sk


#: size distributions of a source and their core codes (hidem_sources size_*)
SIZES = {"uniform": 1, "volume": 2, "lognormal": 3, "discrete": 4}
#: the most radii of a discrete size distribution (hidem_sources max_sizes)
MAX_SIZES = 16


@dataclass
class SizeDistribution:
    """A source's size distribution, as the core draws it from the source's stream:
    kind "uniform" (radius uniform in [rmin, rmax]), "volume" (volume uniform in
    [rmin^3, rmax^3]), "lognormal" (ln r normal about ln median with deviation sigma,
    truncated to [rmin, rmax] by drawing again) or "discrete" (radii [m] with fractions,
    by mass or by number). rmin, rmax [m]: the smallest and largest radius it gives."""

    kind: str
    rmin: float
    rmax: float
    median: float = 0.0
    sigma: float = 0.0
    radii: tuple = ()
    fractions: tuple = ()
    by_mass: bool = True

    def number_probabilities(self) -> np.ndarray:
        """A discrete distribution's probability of each radius by number."""
        w = np.asarray(self.fractions, dtype=float)
        if self.by_mass:
            w = w / np.asarray(self.radii, dtype=float) ** 3
        return w / w.sum()

    def mean_volume(self) -> float:
        """The mean particle volume [m^3] it gives (lognormal: of the truncated law,
        numerically)."""
        a, b = self.rmin, self.rmax
        if self.kind == "discrete":
            r = np.asarray(self.radii, dtype=float)
            return float(self.number_probabilities() @ (4 / 3 * math.pi * r ** 3))
        if self.kind == "uniform":
            return math.pi / 3 * (b ** 4 - a ** 4) / (b - a) if b > a else 4 / 3 * math.pi * a ** 3
        if self.kind == "volume":
            return 4 / 3 * math.pi * 0.5 * (a ** 3 + b ** 3)
        if self.sigma == 0:
            return 4 / 3 * math.pi * self.median ** 3
        z = np.linspace(math.log(a / self.median) / self.sigma,
                        math.log(b / self.median) / self.sigma, 4001)
        w = np.exp(-0.5 * z * z)
        r3 = (self.median * np.exp(self.sigma * z)) ** 3
        trap = getattr(np, "trapezoid", None) or np.trapz
        return float(4 / 3 * math.pi * trap(w * r3, z) / trap(w, z))


def size_distribution(radius, radius_max=None) -> SizeDistribution:
    """Read a source's ``radius`` argument: a number [m] (with ``radius_max``: radii
    uniform in [radius, radius_max]), or a tuple ("uniform", rmin, rmax), ("volume",
    rmin, rmax), ("lognormal", median, sigma[, rmin, rmax]) (default truncation
    median exp(-/+ 3 sigma), as hidem.packing's) or ("discrete", radii, fractions[,
    "mass" | "number"]) (fractions by mass by default, as LIGGGHTS' particle
    distributions take them). ValueError naming the bad value and what is allowed."""
    if radius is None:
        raise ValueError("radius [m] is required (radius_max for a size distribution)")
    if not (isinstance(radius, tuple) and radius and isinstance(radius[0], str)):
        r0 = chk.real("radius", radius, lo=0, lo_open=True, unit="m")
        r1 = r0 if radius_max is None else chk.real("radius_max", radius_max, lo=r0,
                                                    unit="m")
        return SizeDistribution("uniform", r0, r1)
    if radius_max is not None:
        raise ValueError("radius_max goes with a number radius; a size distribution "
                         f"{radius[0]!r} carries its own bounds")
    kind = radius[0]
    if kind not in SIZES:
        raise ValueError(f"radius = {radius!r}: the size distribution must be one of "
                         f"{', '.join(repr(k) for k in SIZES)}")
    if kind in ("uniform", "volume"):
        if len(radius) != 3:
            raise ValueError(f"radius = ({kind!r}, rmin, rmax) needs exactly 2 numbers, got "
                             f"{radius!r}")
        r0 = chk.real("rmin", radius[1], lo=0, lo_open=True, unit="m")
        r1 = chk.real("rmax", radius[2], lo=r0, unit="m")
        return SizeDistribution(kind, r0, r1)
    if kind == "lognormal":
        if len(radius) not in (3, 5):
            raise ValueError("radius = ('lognormal', median, sigma[, rmin, rmax]) needs 2 or "
                             f"4 numbers, got {radius!r}")
        med = chk.real("median", radius[1], lo=0, lo_open=True, unit="m")
        sig = chk.real("sigma", radius[2], lo=0)
        if len(radius) == 5:
            r0 = chk.real("rmin", radius[3], lo=0, lo_open=True, unit="m")
            r1 = chk.real("rmax", radius[4], lo=r0, unit="m")
            if not r0 <= med <= r1:
                raise ValueError(f"a lognormal's truncation needs rmin <= median <= rmax, got "
                                 f"rmin = {r0!r}, median = {med!r}, rmax = {r1!r} m")
        else:
            r0, r1 = med * math.exp(-3 * sig), med * math.exp(3 * sig)
        if sig > 0:
            cdf = [0.5 * (1 + math.erf(math.log(x / med) / (sig * math.sqrt(2))))
                   for x in (r0, r1)]
            if cdf[1] - cdf[0] < 0.01:
                raise ValueError(f"the lognormal (median {med!r} m, sigma {sig!r}) puts "
                                 f"{cdf[1] - cdf[0]:.3g} of its draws in [rmin, rmax] = "
                                 f"[{r0!r}, {r1!r}] m; give a window holding >= 1 %")
        return SizeDistribution(kind, r0, r1, median=med, sigma=sig)
    if len(radius) not in (3, 4):
        raise ValueError("radius = ('discrete', radii, fractions[, 'mass' | 'number']) needs "
                         f"2 or 3 items, got {radius!r}")
    rr = np.asarray(chk.real_array("radii", radius[1]), dtype=float).ravel()
    fr = np.asarray(chk.real_array("fractions", radius[2]), dtype=float).ravel()
    if not 1 <= len(rr) <= MAX_SIZES or len(fr) != len(rr):
        raise ValueError(f"a discrete distribution needs 1 to {MAX_SIZES} radii and as many "
                         f"fractions, got {len(rr)} radii and {len(fr)} fractions")
    if not (np.isfinite(rr).all() and (rr > 0).all()):
        raise ValueError(f"radii = {rr.tolist()} must be finite and > 0 m")
    if not (np.isfinite(fr).all() and (fr >= 0).all() and fr.sum() > 0):
        raise ValueError(f"fractions = {fr.tolist()} must be finite, >= 0 and not all 0")
    by = radius[3] if len(radius) == 4 else "mass"
    if by not in ("mass", "number"):
        raise ValueError(f"the fractions are by 'mass' or 'number', got {by!r}")
    return SizeDistribution(kind, float(rr.min()), float(rr.max()), radii=tuple(rr.tolist()),
                            fractions=tuple(fr.tolist()), by_mass=by == "mass")


def add_source(sim, region: _Region, rate: Optional[float] = None,
               count: Optional[int] = None, radius: float = None,
               radius_max: Optional[float] = None, velocity=(0.0, 0.0, 0.0),
               material: int = 0, seed: int = 0, start: Optional[float] = None,
               stop: float = math.inf, tries: int = 100) -> Source:
    """See Simulation.add_source."""
    if not isinstance(region, _Region):
        raise ValueError(f"region = {region!r} must be a hidem.sources Box, Cylinder, Cap "
                         f"or Band")
    if (rate is None) == (count is None):
        raise ValueError("give exactly one of rate [kg/s] and count [particles]")
    sizes = size_distribution(radius, radius_max)
    r0, r1 = sizes.rmin, sizes.rmax
    vel = _vec("velocity", velocity)
    mats = sim.materials
    material = chk.index("material", material, len(mats), "material")
    seed = chk.integer("seed", seed, lo=0, hi=None)
    tries = chk.integer("tries", tries, lo=1)
    start = sim.time if start is None else chk.real("start", start, unit="s")
    stop = float(stop)
    if not (stop > start):
        raise ValueError(f"stop = {stop!r} s must be > start = {start!r} s")
    pts = region.sample(8192)
    if len(pts) == 0:
        raise ValueError(f"the {region.kind} source is too thin to hold a point of a "
                         f"sample of its bounding box (zero size?)")
    if not (region.depth(pts) >= r1).any():
        raise ValueError(f"radius = {r1!r} m is larger than the {region.kind} region (no "
                         f"sphere of it fits inside)")
    _check_walls(sim, region, pts)
    # what the region can hold: its volume (Monte Carlo over its bounding box) at a
    # random close packing fraction of 0.64
    vol = region.volume(8192)
    rho = mats[material].density
    cap_mass = 0.64 * vol * rho
    if rate is not None:
        amount = chk.real("rate", rate, lo=0, lo_open=True, unit="kg/s")
        mode = "rate"
        if math.isfinite(stop) and amount * (stop - start) > cap_mass:
            raise ValueError(f"rate = {rate!r} kg/s over [{start!r}, {stop!r}] s is "
                             f"{amount * (stop - start):.4g} kg; the region holds at most "
                             f"about {cap_mass:.4g} kg (0.64 of its volume)")
    else:
        amount = float(chk.integer("count", count, lo=1, hi=None))
        mode = "count"
        if not math.isfinite(stop):
            raise ValueError("count needs a finite stop [s] (the particles are inserted "
                             "at an even rate over [start, stop])")
        vmin = 4 / 3 * math.pi * r0 ** 3
        if amount * vmin > 0.64 * vol:
            raise ValueError(f"count = {count!r} spheres of radius >= {r0!r} m need "
                             f"{amount * vmin:.4g} m^3; the region holds at most about "
                             f"{int(0.64 * vol / vmin)} of them")
    for sk in sim._sinks:
        f = _covered(region, sk.region)
        if f > 0.5:
            raise ValueError(f"sink {sk.index} covers {100 * f:.0f} % of this source's "
                             f"region: what it inserts would be removed at once")
    k = call_core(_core.hd_add_source, sim.handle, SHAPES[region.kind], region.geometry(),
                  1 if mode == "rate" else 2, amount, r0, r1, vel, material + 1, seed,
                  start, stop, tries)
    if sizes.kind != "uniform":
        _set_sizes(sim, int(k), sizes)
    src = Source(sim, int(k) - 1, region, mode)
    src.sizes = sizes
    src.params = {"amount": amount, "velocity": vel.tolist(), "material": material,
                  "seed": seed, "start": start, "stop": stop, "tries": tries}
    sim._sources.append(src)
    return src


def _set_sizes(sim, k: int, sizes: SizeDistribution) -> None:
    """Hand source k's (1-based) size distribution to the core. A refusal there (none
    expected after size_distribution's checks) would leave the source added with
    uniform radii, so the checks above are the complete ones."""
    radii = np.zeros(MAX_SIZES)
    fr = np.zeros(MAX_SIZES)
    radii[:len(sizes.radii)] = sizes.radii
    fr[:len(sizes.fractions)] = sizes.fractions
    call_core(_core.hd_set_source_sizes, sim.handle, k, SIZES[sizes.kind],
              np.array([sizes.median, sizes.sigma]), len(sizes.radii), radii, fr,
              1 if sizes.by_mass else 0)


def exchange_report(sim) -> dict:
    """What the core's sinks and sources did: {"sinks": [{"removed", "removed_mass"}],
    "sources": [{"inserted", "inserted_mass", "target", "failed_attempts",
    "recycled_mass"}]} (read from the core: also after a restart)."""
    out = {"sinks": [], "sources": []}
    for kind, key in ((1, "sinks"), (2, "sources")):
        nk = int(call_core(_core.hd_exchange_report, sim.handle, kind, 0)[0])
        for k in range(1, nk + 1):
            v = call_core(_core.hd_exchange_report, sim.handle, kind, k)[1]
            if kind == 1:
                out[key].append({"removed": int(v[0]), "removed_mass": float(v[1])})
            else:
                out[key].append({"inserted": int(v[0]), "inserted_mass": float(v[1]),
                                 "target": float(v[2]), "failed_attempts": int(v[3]),
                                 "recycled_mass": float(v[4])})
    return out


def before_chunk(sim) -> None:
    """Evaluate the callable fields at the present time and give the core their values
    (Simulation.run calls this before every chunk)."""
    for d in sim._driven:
        if callable(d.velocity):
            mode, vel, sp, vc = _field(d.region, d.velocity(sim.time))
            call_core(_core.hd_set_driven_velocity, sim.handle, d.index + 1, mode, vel, sp, vc)


def exchange_namelist_groups(sim) -> tuple:
    """The program's &source and &sink groups ([items], [items]) of sim's sources and
    sinks, as they were added. Refused (ValueError) when one has already acted (inserted,
    tried or removed anything) or the Python objects are not there (after a restart):
    such a state goes to the program through a checkpoint (``restart_file``), which
    carries each source's stream and accounts."""
    rep = exchange_report(sim)
    if len(rep["sources"]) != len(sim._sources) or len(rep["sinks"]) != len(sim._sinks):
        raise ValueError("the sources and sinks of a restarted simulation go to the "
                         "program through a checkpoint (checkpoint.write, then "
                         "restart_file)")
    for r in rep["sources"]:
        if r["inserted"] or r["failed_attempts"] or r["recycled_mass"]:
            raise ValueError("a source that has inserted or tried goes to the program "
                             "through a checkpoint (checkpoint.write, then restart_file): "
                             "its stream and accounts are not in the program's input")
    for r in rep["sinks"]:
        if r["removed"]:
            raise ValueError("a sink that has removed particles goes to the program through "
                             "a checkpoint (checkpoint.write, then restart_file)")
    srcs, sinks = [], []
    for src in sim._sources:
        p, z = src.params, src.sizes
        items = [("shape", src.region.kind)] + src.region.namelist_items()
        items.append(("rate", p["amount"]) if src.mode == "rate"
                     else ("count", int(p["amount"])))
        # the program's clock starts at 0: the times relative to now (the same numbers
        # at time 0)
        t0 = sim.time
        items += [("rmin", z.rmin), ("rmax", z.rmax), ("velocity", p["velocity"]),
                  ("source_material", p["material"]), ("seed", p["seed"]),
                  ("start", p["start"] - t0)]
        if math.isfinite(p["stop"]):
            items.append(("stop", p["stop"] - t0))
        items += [("tries", p["tries"]), ("distribution", z.kind)]
        if z.kind == "lognormal":
            items += [("median", z.median), ("sigma", z.sigma)]
        if z.kind == "discrete":
            items += [("radii", list(z.radii)), ("fractions", list(z.fractions)),
                      ("fractions_by", "mass" if z.by_mass else "number")]
        srcs.append(items)
    for sk in sim._sinks:
        items = [("shape", sk.region.kind)] + sk.region.namelist_items()
        items.append(("recycle_to", -1 if sk.recycle_to is None else sk.recycle_to.index))
        sinks.append(items)
    return srcs, sinks


def namelist_groups(sim) -> list:
    """The program's &driven groups [(items)] of sim's regions, with each field as it is
    now (a callable's present value: the program has no callables)."""
    out = []
    for d in sim._driven:
        f = d.field_now()
        items = [("shape", d.region.kind)] + d.region.namelist_items()
        items += [("field", f["kind"]), ("drive_velocity", f["velocity"].tolist()),
                  ("speed", f["speed"]), ("field_center", f["center"].tolist()),
                  ("edge", float(d.edge))]
        out.append(items)
    return out
