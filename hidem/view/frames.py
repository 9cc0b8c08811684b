"""What the live view sends to the page, computed with NumPy only (no web library here).

A frame is the particles (positions as float32, an RGB colour per particle as uint8, one
point cloud per radius class, since a point cloud has one point size) and the walls as
one triangle mesh. Above ``max_points`` a fixed, seeded sample of the particles is sent
(the same particles in every frame, so the picture does not flicker), and the page says
so. Everything here is SI: positions and radii in m, speeds in m/s, forces in N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ["COLOUR_FIELDS", "Decimation", "RadiusClasses", "colour_lut", "colours",
           "encode_points", "encode_particles", "frame_order", "FrameOrder", "wall_mesh", "walls_mesh", "scene_box"]

#: the built-in colour fields: name -> what the page calls it
COLOUR_FIELDS = {"speed": "speed [m/s]", "material": "material", "id": "id",
                 "force": "|force| [N]"}


@dataclass
class Decimation:
    """Which particles a frame shows: all of them (``keep`` None) or a sorted, seeded
    random sample of ``max_points`` of the ``n``."""

    n: int
    max_points: int
    keep: Optional[np.ndarray] = None

    @classmethod
    def make(cls, n: int, max_points: int, seed: int = 0) -> "Decimation":
        """The sample for n particles: none when n <= max_points."""
        if n <= max_points:
            return cls(n, max_points, None)
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.choice(n, size=max_points, replace=False)).astype(np.intp)
        return cls(n, max_points, keep)

    @property
    def shown(self) -> int:
        """Particles shown."""
        return self.n if self.keep is None else len(self.keep)

    def note(self) -> str:
        """The sentence the page shows about decimation ('' when none)."""
        if self.keep is None:
            return ""
        return (f"showing {self.shown:,} of {self.n:,} particles (a fixed random sample, "
                f"1 in {self.n / self.shown:.3g}; max_points = {self.max_points:,})")

    def take(self, a: np.ndarray) -> np.ndarray:
        """The rows of ``a`` (n, ...) that are shown."""
        return a if self.keep is None else a[self.keep]


@dataclass
class RadiusClasses:
    """Radii in at most ``max_classes`` classes (log-spaced between the smallest and the
    largest radius): ``index[c]`` the particles (of those shown) of class c, drawn with
    the point diameter ``2 * radius[c]`` (the class's median radius). One class, and no
    index array, when all radii are within 1 % of each other."""

    radius: np.ndarray
    index: Optional[list]

    @classmethod
    def make(cls, radii: np.ndarray, max_classes: int = 8) -> "RadiusClasses":
        """The classes of ``radii`` [m] (those shown)."""
        r = np.asarray(radii, dtype=float)
        if r.size == 0:
            return cls(np.array([1.0]), None)
        lo, hi = float(r.min()), float(r.max())
        if hi <= 1.01 * lo:
            return cls(np.array([float(np.median(r))]), None)
        edges = np.geomspace(lo, hi, max_classes + 1)
        cls_of = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, max_classes - 1)
        rad, idx = [], []
        for c in range(max_classes):
            sel = np.flatnonzero(cls_of == c)
            if sel.size:
                rad.append(float(np.median(r[sel])))
                idx.append(sel.astype(np.intp))
        return cls(np.array(rad), idx)


def colour_lut(name: str = "viridis") -> np.ndarray:
    """A (256, 3) uint8 table of a Matplotlib colour map."""
    import matplotlib  # noqa: PLC0415
    cmap = matplotlib.colormaps[name]
    return np.round(cmap(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0).astype(np.uint8)


_TAB10 = None


def _tab10() -> np.ndarray:
    global _TAB10
    if _TAB10 is None:
        import matplotlib  # noqa: PLC0415
        _TAB10 = np.round(np.asarray(matplotlib.colormaps["tab10"].colors)[:, :3]
                          * 255.0).astype(np.uint8)
    return _TAB10


def colours(values: np.ndarray, lut: np.ndarray, categorical: bool = False,
            limits: Optional[tuple] = None) -> tuple:
    """(rgb (m, 3) uint8, (lo, hi)) for ``values`` (m,): a categorical field (material)
    cycles through tab10, a continuous one is mapped linearly from lo..hi (default its
    finite min..max) onto the table ``lut`` (non-finite values get its lowest colour, a
    field of one value its middle one)."""
    v = np.asarray(values)
    if categorical:
        t = _tab10()
        return t[np.mod(v.astype(np.int64), len(t))], (0.0, float(len(t) - 1))
    v = v.astype(np.float32, copy=False)
    vmin, vmax = (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
    finite = math.isfinite(vmin) and math.isfinite(vmax)
    if limits is None:
        lo, hi = vmin, vmax
        if not finite:
            fin = v[np.isfinite(v)]
            lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    else:
        lo, hi = float(limits[0]), float(limits[1])
    if hi > lo:
        q = v - np.float32(lo)
        q *= np.float32(255.0 / (hi - lo))
    else:                           # one value: the middle of the table
        q = np.full(v.shape, 127.0, np.float32)
    np.clip(q, 0.0, 255.0, out=q)
    if not finite:
        q[~np.isfinite(q)] = 0.0
    # np.take along axis 0 gathers whole rows: several times faster than lut[q]
    return np.take(lut, q.astype(np.uint8), axis=0), (lo, hi)


@dataclass
class FrameOrder:
    """The particles a frame sends, class after class: ``index`` 0-based into all n
    (``index[bounds[c]:bounds[c + 1]]`` are those of radius class c), ``core`` the same
    1-based for the core, so that one gather pass writes every point cloud
    contiguously."""

    index: np.ndarray
    core: np.ndarray
    bounds: np.ndarray


def frame_order(dec: Decimation, classes: RadiusClasses) -> FrameOrder:
    """The ``FrameOrder`` of a decimation and its radius classes: computed once per set
    of particles (the view keeps it)."""
    if classes.index is None:
        sel = [np.arange(dec.shown, dtype=np.intp)]
    else:
        sel = classes.index
    local = np.concatenate(sel) if len(sel) > 1 else sel[0]
    order = local if dec.keep is None else dec.keep[local]
    bounds = np.concatenate([[0], np.cumsum([len(i) for i in sel])]).astype(np.intp)
    return FrameOrder(order.astype(np.intp), (order + 1).astype(np.int32), bounds)


def _clouds(pts: np.ndarray, rgb: np.ndarray, classes: RadiusClasses,
            bounds: np.ndarray) -> list:
    return [(pts[bounds[c]:bounds[c + 1]], rgb[bounds[c]:bounds[c + 1]], 2.0 * float(r))
            for c, r in enumerate(classes.radius)]


def encode_points(positions: np.ndarray, rgb: np.ndarray, dec: Decimation,
                  classes: RadiusClasses) -> list:
    """The point clouds of one frame: a list of (points (m, 3) float32, rgb (m, 3) uint8,
    point diameter [m]) per radius class. ``positions`` are all n particles [m]
    (float64), ``rgb`` the colours of the particles shown (from ``colours``)."""
    pts = dec.take(positions).astype(np.float32)
    if classes.index is None:
        return [(pts, rgb, 2.0 * float(classes.radius[0]))]
    return [(pts[i], rgb[i], 2.0 * float(r)) for i, r in zip(classes.index, classes.radius)]


def encode_particles(positions: np.ndarray, field: np.ndarray, colour: str,
                     dec: Decimation, classes: RadiusClasses, lut: np.ndarray,
                     order: Optional[FrameOrder] = None, limits: Optional[tuple] = None) -> tuple:
    """A frame's particles as sent: (point clouds (see ``encode_points``), (lo, hi) of
    the colour scale). ``positions`` (n, 3) [m] and ``field`` of all n particles:
    (n, 3) vectors for speed [m/s] and force [N] (their length is shown), (n,) values
    otherwise; ``colour`` its name; ``order`` the ``frame_order(dec, classes)`` kept by
    the caller (computed here when None); ``limits`` a fixed colour scale (default the
    finite range of the particles shown).

    Continuous fields go through the core's one-pass gather (``hd_frame_encode``, with
    the GIL released, so the run's thread and the web server are not held up);
    ``material`` (categorical) is mapped here."""
    from .. import _core                # noqa: PLC0415  (the compiled core, no web library)
    from ..errors import call_core      # noqa: PLC0415
    fo = frame_order(dec, classes) if order is None else order
    pos = np.asarray(positions, dtype=np.float64)
    if colour == "material":
        pts = pos[fo.index].astype(np.float32)
        rgb, lim = colours(np.asarray(field)[fo.index], lut, categorical=True)
        return _clouds(pts, rgb, classes, fo.bounds), lim
    f = np.asarray(field, dtype=np.float64)
    f = f.reshape(1, -1) if f.ndim == 1 else f.T
    lohi = np.array([0.0, 1.0] if limits is None else limits, dtype=np.float64)
    ptsT, rgbT = call_core(_core.hd_frame_encode, pos.T, f, fo.core,
                           lut.view(np.int8).T, int(limits is None), lohi)
    rgb = rgbT.T.view(np.uint8)
    return _clouds(ptsT.T, rgb, classes, fo.bounds), (float(lohi[0]), float(lohi[1]))


# ---- walls ------------------------------------------------------------------------

def scene_box(positions: np.ndarray, radii: np.ndarray, walls: list) -> tuple:
    """(lo, hi) [m]: a box around the particles and the bounded walls, to clip the
    unbounded ones (planes, infinite cylinders) for drawing."""
    from ..io.render import _scene_box  # noqa: PLC0415
    return _scene_box({"position": positions, "radius": radii}, walls)


def _frame_of(a: np.ndarray) -> tuple:
    a = a / np.linalg.norm(a)
    t = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(a, t)
    u /= np.linalg.norm(u)
    return a, u, np.cross(a, u)


def _fan(v: np.ndarray) -> tuple:
    k = len(v)
    f = np.array([[0, i, i + 1] for i in range(1, k - 1)], dtype=np.int32).reshape(-1, 3)
    return v, f


def _tube(p, a, radius, s0, s1, seg=48) -> tuple:
    a, u, w = _frame_of(np.asarray(a, dtype=float))
    q = np.linspace(0.0, 2.0 * math.pi, seg, endpoint=False)
    ring = radius * (np.cos(q)[:, None] * u + np.sin(q)[:, None] * w)
    v = np.vstack([p + s0 * a + ring, p + s1 * a + ring])
    i = np.arange(seg)
    j = (i + 1) % seg
    f = np.vstack([np.column_stack([i, j, seg + j]), np.column_stack([i, seg + j, seg + i])])
    return v, f.astype(np.int32)


def _sphere(c, radius, nlat=16, nlon=32) -> tuple:
    th = np.linspace(0.0, math.pi, nlat + 1)
    ph = np.linspace(0.0, 2.0 * math.pi, nlon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = c + radius * np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)],
                              axis=-1).reshape(-1, 3)
    f = []
    for a in range(nlat):
        for b in range(nlon):
            p0, p1 = a * nlon + b, a * nlon + (b + 1) % nlon
            f.append([p0, p0 + nlon, p1 + nlon])
            f.append([p0, p1 + nlon, p1])
    return v, np.array(f, dtype=np.int32)


def wall_mesh(w: dict, lo, hi) -> tuple:
    """(vertices (k, 3) [m], faces (m, 3) int32) of one wall from its ``wall_state``:
    a polygon as a fan of triangles, a plane as its cut through the box [lo, hi], a
    cylinder as a tube (an infinite one over the box), a sphere as a UV sphere."""
    from ..io.render import _plane_box_polygon  # noqa: PLC0415
    kind = w["kind"]
    if kind == "polygon":
        return _fan(np.asarray(w["vertices"], dtype=float))
    p = np.asarray(w["point"], dtype=float)
    a = np.asarray(w["normal"], dtype=float)
    if kind == "plane":
        return _fan(_plane_box_polygon(p, a / np.linalg.norm(a), lo, hi))
    if kind == "sphere":
        return _sphere(p, float(w["radius"]))
    h = float(w.get("half_length", 0.0))
    if h > 0:
        s0, s1 = -h, h
    else:
        corners = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1],
                             lo[2] if i & 4 == 0 else hi[2]] for i in range(8)])
        s = (corners - p) @ (a / np.linalg.norm(a))
        s0, s1 = float(s.min()), float(s.max())
    return _tube(p, a, float(w["radius"]), s0, s1)


def walls_mesh(states: list, lo, hi) -> tuple:
    """All walls as one mesh: (vertices (k, 3) float32 [m], faces (m, 3) int32); empty
    arrays when there are none."""
    vs, fs, off = [], [], 0
    for w in states:
        v, f = wall_mesh(w, lo, hi)
        if len(f) == 0:
            continue
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    if not vs:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    return np.vstack(vs).astype(np.float32), np.vstack(fs).astype(np.int32)
