"""Walls: infinite planes, finite convex polygons, cylinders and spheres, and builders for boxes
and drums. All lengths in metres.

A wall may move: a translation velocity [m/s] and an angular velocity [rad/s] about an
axis through ``center`` [m], changeable between run chunks (``Simulation.set_wall_motion``).
``material=None`` makes the wall rigid (its terms drop out of the pair's E* and G*; the
particle's own e, mu and kn apply).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from .errors import shown
from . import _checks as chk

__all__ = ["Plane", "Polygon", "Cylinder", "Sphere", "box", "hexagonal_drum", "Wall"]


def _vec(name: str, v, nonzero: bool = False) -> np.ndarray:
    a = chk.real_array(name, v)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {shown(v)}")
    if nonzero and not np.linalg.norm(a) > 0:
        raise ValueError(f"{name} must be non-zero, got {shown(v)}")
    return a


@dataclass
class _Motion:
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    center: Optional[np.ndarray] = None


class Wall:
    """Base of the wall kinds; see Plane, Polygon, Cylinder."""

    kind = 0

    def __init__(self, material: Optional[int] = None, velocity=(0, 0, 0),
                 angular_velocity=(0, 0, 0), center=None):
        if material is not None and (isinstance(material, (bool, np.bool_)) or
                                     not isinstance(material, (int, np.integer))
                                     or material < 0):
            raise ValueError(f"wall material must be None (rigid) or an index >= 0, "
                             f"got {material!r}")
        self.material = None if material is None else int(material)
        self.motion = _Motion(_vec("velocity", velocity),
                              _vec("angular_velocity", angular_velocity),
                              None if center is None else _vec("center", center))

    def _core_args(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _default_center(self) -> np.ndarray:
        return np.zeros(3)


class Plane(Wall):
    """An infinite plane through ``point`` with unit ``normal``; particles live on the
    side the normal points to.

    Parameters
    ----------
    point : 3 floats [m]
    normal : 3 floats, non-zero (normalised here)
    material, velocity, angular_velocity, center : see the module docstring.
    """

    kind = 1

    def __init__(self, point, normal, **kw):
        super().__init__(**kw)
        self.point = _vec("Plane point", point)
        n = _vec("Plane normal", normal, nonzero=True)
        self.normal = n / np.linalg.norm(n)

    def _core_args(self):
        return (self.kind, self.point, self.normal, 0.0, 0.0, 0, np.zeros((3, 1), order="F"))

    def _default_center(self):
        return self.point


class Polygon(Wall):
    """A finite, planar, convex polygon (both faces are solid).

    Parameters
    ----------
    vertices : (k, 3) array [m], k >= 3, in order around the polygon, coplanar, convex.
    material, velocity, angular_velocity, center : see the module docstring.
    """

    kind = 2

    def __init__(self, vertices, **kw):
        super().__init__(**kw)
        v = chk.real_array("Polygon vertices", vertices)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise ValueError(f"Polygon vertices must have shape (k, 3) with k >= 3, "
                             f"got {v.shape}")
        if v.shape[0] > 64:
            raise ValueError(f"a Polygon has at most 64 vertices, got {v.shape[0]}")
        if not np.all(np.isfinite(v)):
            raise ValueError("Polygon vertices must be finite")
        _check_polygon(v)
        self.vertices = np.ascontiguousarray(v, dtype=np.float64)

    def _core_args(self):
        return (self.kind, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0, 0.0, 0,
                np.asfortranarray(self.vertices.T))

    def _default_center(self):
        return self.vertices.mean(axis=0)


def _check_polygon(v: np.ndarray) -> None:
    """Name what is wrong with a flat, collinear or self-intersecting vertex loop (the
    core refuses these too, but can only call them degenerate). Non-planar and
    non-convex loops are left to the core's own checks."""
    c = v.mean(axis=0)
    d = v - c
    scale = float(np.max(np.linalg.norm(d, axis=1)))
    if not scale > 0:
        raise ValueError("Polygon vertices are all one point")
    k = v.shape[0]
    # twice the vector area (Newell): zero for a line, and for a loop whose halves
    # wind in opposite senses (a bow tie)
    area2 = np.cross(d, np.roll(d, -1, axis=0)).sum(axis=0)
    edges = np.roll(v, -1, axis=0) - v
    spans = np.cross(edges, np.roll(edges, -1, axis=0))
    if np.linalg.norm(spans, axis=1).max() <= 1e-12 * scale**2:
        raise ValueError(f"Polygon vertices are collinear ({k} points on one line): a "
                         f"polygon needs an area")
    if np.linalg.norm(area2) <= 1e-12 * scale**2 or _edges_cross(v):
        raise ValueError("Polygon vertices: the outline crosses itself (give the vertices "
                         "in order around the polygon)")


def _edges_cross(v: np.ndarray) -> bool:
    """True when two non-adjacent edges of the (planar) loop intersect."""
    k = v.shape[0]
    c = v.mean(axis=0)
    d = v - c
    nrm = np.cross(d, np.roll(d, -1, axis=0)).sum(axis=0)
    ax = int(np.argmax(np.abs(nrm)))
    p = np.delete(v, ax, axis=1)     # project onto the plane most nearly the polygon's

    def orient(a, b, q):
        return (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
    for i in range(k):
        a, b = p[i], p[(i + 1) % k]
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue
            q, r = p[j], p[(j + 1) % k]
            if orient(a, b, q) * orient(a, b, r) < 0 and orient(q, r, a) * orient(q, r, b) < 0:
                return True
    return False


class Cylinder(Wall):
    """A cylinder of ``radius`` about the axis through ``point`` along ``axis``.

    Parameters
    ----------
    point : 3 floats [m], a point of the axis (the middle when finite)
    axis : 3 floats, non-zero
    radius : float [m], > 0
    half_length : float [m], >= 0; 0 means infinite (no end caps in either case)
    inside : bool, True when the particles are inside (a drum), False for a post
    material, velocity, angular_velocity, center : see the module docstring.
    """

    kind = 3

    def __init__(self, point, axis, radius, half_length=0.0, inside=True, **kw):
        super().__init__(**kw)
        self.point = _vec("Cylinder point", point)
        a = _vec("Cylinder axis", axis, nonzero=True)
        self.axis = a / np.linalg.norm(a)
        self.radius = chk.real("Cylinder radius", radius, lo=0, lo_open=True, unit="m")
        self.half_length = chk.real("Cylinder half_length", half_length,
                                    lo=0, unit="m; 0 = infinite")
        self.inside = chk.flag("Cylinder inside", inside)

    def _core_args(self):
        return (self.kind, self.point, self.axis, self.radius, self.half_length,
                int(self.inside), np.zeros((3, 1), order="F"))

    def _default_center(self):
        return self.point


class Sphere(Wall):
    """A sphere of ``radius`` about ``center``: a planet's core (particles outside,
    ``inside=False``) or a spherical container (``inside=True``).

    Parameters
    ----------
    center : 3 floats [m]
    radius : float [m], > 0
    inside : bool, True when the particles are inside
    material, velocity, angular_velocity : see the module docstring (the rotation centre
        defaults to the sphere's centre).
    """

    kind = 4

    def __init__(self, center, radius, inside=False, **kw):
        super().__init__(**kw)
        self.center = _vec("Sphere center", center)
        self.radius = chk.real("Sphere radius", radius, lo=0, lo_open=True, unit="m")
        self.inside = chk.flag("Sphere inside", inside)

    def _core_args(self):
        return (self.kind, self.center, np.array([0.0, 0.0, 1.0]), self.radius, 0.0,
                int(self.inside), np.zeros((3, 1), order="F"))

    def _default_center(self):
        return self.center


def box(lo: Sequence[float], hi: Sequence[float], open_top: bool = False,
        kind: str = "plane", material: Optional[int] = None) -> list:
    """The walls of an axis-aligned box [lo, hi] with the particles inside.

    Parameters
    ----------
    lo, hi : 3 floats [m], lo < hi
    open_top : leave out the +z face
    kind : "plane" (six infinite planes; fastest) or "polygon" (six finite rectangles)
    material : wall material index, None = rigid
    """
    lo = _vec("box lo", lo)
    hi = _vec("box hi", hi)
    if not np.all(hi > lo):
        raise ValueError(f"box needs hi > lo on every axis, got lo={lo}, hi={hi}")
    walls = []
    for ax in range(3):
        for side, val in ((0, lo[ax]), (1, hi[ax])):
            if open_top and ax == 2 and side == 1:
                continue
            n = np.zeros(3)
            n[ax] = 1.0 if side == 0 else -1.0
            if kind == "plane":
                p = lo.copy() if side == 0 else hi.copy()
                walls.append(Plane(p, n, material=material))
            elif kind == "polygon":
                a, b = [k for k in range(3) if k != ax]
                corners = []
                for ca, cb in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    c = np.zeros(3)
                    c[ax] = val
                    c[a] = (lo[a], hi[a])[ca]
                    c[b] = (lo[b], hi[b])[cb]
                    corners.append(c)
                walls.append(Polygon(np.array(corners), material=material))
            else:
                raise ValueError(f"box kind = {kind!r}: use 'plane' or 'polygon'")
    return walls


def hexagonal_drum(center, axis, radius: float, length: float,
                   material: Optional[int] = None, phase: float = 0.0) -> list:
    """A closed hexagonal drum: six rectangular sides and two hexagonal end caps.

    Parameters
    ----------
    center : 3 floats [m], the middle of the drum (also its rotation centre)
    axis : 3 floats, the drum axis (non-zero)
    radius : float [m], circumradius of the hexagon (distance from the axis to a corner)
    length : float [m], inside length along the axis
    material : wall material index, None = rigid
    phase : float [rad], rotation of the hexagon about the axis

    Returns
    -------
    list of 8 Polygon walls, each with ``center`` set to the drum centre so that one
    angular velocity turns the drum as a body.
    """
    c = _vec("drum center", center)
    a = _vec("drum axis", axis, nonzero=True)
    a = a / np.linalg.norm(a)
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"drum radius = {shown(radius)} must be finite and > 0 [m]")
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"drum length = {shown(length)} must be finite and > 0 [m]")
    # an orthonormal frame (u, v, a)
    t = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, t)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    ang = phase + np.arange(6) * np.pi / 3.0
    ring = [radius * (math.cos(q) * u + math.sin(q) * v) for q in ang]
    h = 0.5 * length
    walls = []
    for k in range(6):
        p0, p1 = ring[k], ring[(k + 1) % 6]
        quad = np.array([c + p0 - h * a, c + p1 - h * a, c + p1 + h * a, c + p0 + h * a])
        walls.append(Polygon(quad, material=material, center=c))
    for s in (-1.0, 1.0):
        cap = np.array([c + p + s * h * a for p in ring])
        walls.append(Polygon(cap, material=material, center=c))
    return walls
