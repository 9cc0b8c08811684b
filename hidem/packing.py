"""Initial particle positions for DEM simulations of spheres.

All generators are pure numpy and vectorised, so they scale to millions of
particles.  Every length is in metres (SI).  Every generator returns a pair
``(positions, radii)``: ``positions`` is a C-contiguous ``float64`` array of
shape ``(n, 3)`` holding sphere centres and ``radii`` a C-contiguous
``float64`` array of shape ``(n,)``.

Generators
----------
``lattice``
    Regular simple-cubic, hcp or fcc arrangement with an optional
    overlap-free random jitter.  Use it for dense packings.
``random_box``, ``random_cylinder``, ``random_shell``
    Random, overlap-free packings inside a container by random sequential
    addition (RSA).  Candidates are proposed in large vectorised batches and
    tested against the spheres already placed with a sparse cell grid
    (sorted linearised cell keys searched with ``np.searchsorted``), so the
    memory never scales with the volume of the bounding box.  Polydisperse
    radii are placed largest first, in size classes spanning a factor of two,
    each class with its own grid; a candidate is checked against every class
    already placed, so size ratios of 10 and more stay cheap.  RSA jams at a
    solid fraction of about 0.38 (monodisperse); past roughly 0.3 it becomes
    slow, and requests it cannot fulfil raise ``ValueError``.

Validation helpers
------------------
``overlaps`` (grid based, not O(N^2)), ``packing_fraction``, and the
container volumes ``box_volume``, ``cylinder_volume``, ``shell_volume``.

Random numbers
--------------
Every random function takes ``rng``: ``None`` (fresh OS entropy), an ``int``
seed or a ``numpy.random.Generator``.  The same seed gives the same result.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = [
    "lattice",
    "random_box",
    "random_cylinder",
    "random_shell",
    "overlaps",
    "packing_fraction",
    "box_volume",
    "cylinder_volume",
    "shell_volume",
    "sphere_volume",
    "DEFAULT_GAP",
    "DEFAULT_MAX_FRACTION",
]

#: Default lattice gap, as a fraction of the sphere diameter: the default
#: lattice spacing is ``2 * radius * (1 + DEFAULT_GAP)``.
DEFAULT_GAP = 0.01

#: Default upper bound on the requested solid fraction for the random
#: generators.  Random sequential addition jams near 0.38 (monodisperse) and
#: becomes very slow well before; above this, use ``lattice``.
DEFAULT_MAX_FRACTION = 0.33

# Relative safety margin used when placing spheres: two spheres are kept at
# least (r_i + r_j) * (1 + _SAFETY) apart so that round-off can never turn a
# near-touching pair into an overlap in later checks.
_SAFETY = 1e-12

# Number of candidates processed in one vectorised step (bounds memory).
_CHUNK = 1 << 15
# Largest and smallest number of candidate positions proposed per RSA round.
_MAX_BATCH = 1 << 18
_MIN_BATCH = 1 << 13
# Cell grids never have more cells than this along one axis.
_MAX_CELLS_PER_AXIS = 1 << 20
# RSA gives up after this many consecutive rounds without a single success.
_PATIENCE = 25
# ... or when finishing would need more candidate positions than
# max(_WORK_LIMIT, _WORK_PER_SPHERE * n).
_WORK_LIMIT = 2e7
_WORK_PER_SPHERE = 100


# --------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------

def _rng(rng):
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, numbers.Integral) and not isinstance(rng, bool)):
        if rng is not None and rng < 0:
            raise ValueError(f"rng seed must be a non-negative int, got {rng!r}")
        return np.random.default_rng(rng)
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    raise ValueError(
        f"rng must be None, a non-negative int seed or a numpy.random.Generator, got {rng!r}"
    )


def _count(n, name="n"):
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        if isinstance(n, numbers.Real) and float(n).is_integer() and not isinstance(n, bool):
            n = int(n)
        else:
            raise ValueError(f"{name} must be an integer >= 0, got {n!r}")
    n = int(n)
    if n < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {n}")
    return n


def _positive(x, name, allow_zero=False):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite real number, got {x!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {rel}, got {x!r}")
    return v


def _vec3(x, name):
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of 3 finite numbers, got {x!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a sequence of 3 finite numbers, got {x!r}")
    return v.copy()


def _radii(radius, n, rng):
    """Turn a radius specification into an array of n radii."""
    if isinstance(radius, tuple) and radius and isinstance(radius[0], str):
        kind = radius[0].lower()
        if kind == "uniform":
            if len(radius) != 3:
                raise ValueError(
                    f"radius=('uniform', rmin, rmax) needs exactly 2 numbers, got {radius!r}"
                )
            rmin = _positive(radius[1], "uniform rmin")
            rmax = _positive(radius[2], "uniform rmax")
            if rmax < rmin:
                raise ValueError(
                    f"uniform radius range needs rmin <= rmax, got rmin={rmin!r}, rmax={rmax!r}"
                )
            r = rng.uniform(rmin, rmax, size=n)
        elif kind == "lognormal":
            if len(radius) not in (3, 5):
                raise ValueError(
                    "radius=('lognormal', median, sigma[, rmin, rmax]) needs 2 or 4 numbers, "
                    f"got {radius!r}"
                )
            med = _positive(radius[1], "lognormal median")
            sig = _positive(radius[2], "lognormal sigma", allow_zero=True)
            if len(radius) == 5:
                rmin = _positive(radius[3], "lognormal rmin")
                rmax = _positive(radius[4], "lognormal rmax")
                if not rmin <= med <= rmax:
                    raise ValueError(
                        "lognormal truncation needs rmin <= median <= rmax, got "
                        f"rmin={rmin!r}, median={med!r}, rmax={rmax!r}"
                    )
            else:
                rmin, rmax = med * math.exp(-3 * sig), med * math.exp(3 * sig)
            r = np.clip(med * np.exp(sig * rng.standard_normal(n)), rmin, rmax)
        else:
            raise ValueError(
                f"radius distribution must be 'uniform' or 'lognormal', got {radius[0]!r}"
            )
        return np.ascontiguousarray(r, dtype=np.float64)
    if callable(radius):
        r = np.asarray(radius(n, rng), dtype=np.float64)
        name = "radius returned by the callable"
    elif np.ndim(radius) == 0:
        return np.full(n, _positive(radius, "radius"), dtype=np.float64)
    else:
        try:
            r = np.asarray(radius, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                "radius must be a number, an array of n radii, a callable f(n, rng) or a "
                f"tuple ('uniform', rmin, rmax) / ('lognormal', median, sigma), got {radius!r}"
            ) from None
        name = "radius"
    if r.shape != (n,):
        raise ValueError(f"{name} must have shape (n,) = ({n},), got shape {r.shape}")
    bad = ~(np.isfinite(r) & (r > 0))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"{name} must be finite and > 0 everywhere, got {float(r[i])!r} at index {i}"
        )
    return np.ascontiguousarray(r)


def _scene(positions, radii):
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got shape {p.shape}")
    n = p.shape[0]
    if not np.all(np.isfinite(p)):
        raise ValueError("positions must be finite, got nan or inf")
    r = np.asarray(radii, dtype=np.float64)
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"radii must have shape (n,) = ({n},), got shape {r.shape}")
    bad = ~(np.isfinite(r) & (r > 0))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"radii must be finite and > 0 everywhere, got {float(r[i])!r} at index {i}"
        )
    return np.ascontiguousarray(p), np.ascontiguousarray(r)


# --------------------------------------------------------------------------
# volumes
# --------------------------------------------------------------------------

def sphere_volume(radii):
    """Volume of spheres, ``4/3 pi r^3`` in m^3 (elementwise; array or float)."""
    r = np.asarray(radii, dtype=np.float64)
    v = (4.0 / 3.0) * np.pi * r**3
    return float(v) if v.ndim == 0 else v


def box_volume(lo, hi):
    """Volume in m^3 of the axis-aligned box ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : sequence of 3 floats
        Lower and upper corners (m), ``hi > lo`` componentwise.

    Raises
    ------
    ValueError
        If a corner is not 3 finite numbers or ``hi <= lo`` on some axis.
    """
    lo, hi = _box(lo, hi)
    return float(np.prod(hi - lo))


def cylinder_volume(cyl_radius, length):
    """Volume ``pi R^2 L`` in m^3 of a cylinder of radius ``cyl_radius`` and ``length`` (m).

    Raises ``ValueError`` unless both are finite and > 0.
    """
    R = _positive(cyl_radius, "cyl_radius")
    L = _positive(length, "length")
    return math.pi * R * R * L


def shell_volume(r_inner, r_outer):
    """Volume ``4/3 pi (r_outer^3 - r_inner^3)`` in m^3 of a spherical shell.

    Raises ``ValueError`` unless ``0 <= r_inner < r_outer`` (both finite).
    """
    ri, ro = _shell(r_inner, r_outer)
    return (4.0 / 3.0) * math.pi * (ro**3 - ri**3)


def packing_fraction(positions, radii, volume):
    """Solid volume fraction: total sphere volume divided by ``volume``.

    Parameters
    ----------
    positions : (n, 3) array
        Sphere centres (m); used only to check the shape of ``radii``.
    radii : (n,) array or float
        Sphere radii (m).
    volume : float
        Container volume (m^3), finite and > 0.

    Returns
    -------
    float
        ``sum(4/3 pi r^3) / volume`` (dimensionless).  Spheres are not
        clipped by the container.

    Raises
    ------
    ValueError
        Bad shapes, non-finite or non-positive radii or volume.
    """
    _, r = _scene(positions, radii)
    v = _positive(volume, "volume")
    return float(np.sum(sphere_volume(r)) / v)


# --------------------------------------------------------------------------
# sparse cell grid
# --------------------------------------------------------------------------

class _Grid:
    """Spheres sorted by linearised cell key; cells are cubes of side h.

    Only occupied cells cost memory.  Neighbour search covers the 3x3x3 block
    of cells around a query point, so h must be >= r_query + r_stored for all
    pairs that must be found.  A layer of empty padding cells around
    [lo, hi] keeps neighbour keys from wrapping around.
    """

    def __init__(self, h, lo, hi):
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        # Very sparse scenes (tiny spheres in a huge domain) get bigger cells
        # so that linearised keys always fit in int64 (<= 2**20 cells/axis).
        span = float(np.max(hi - lo))
        self.h = max(float(h), span / (_MAX_CELLS_PER_AXIS - 3))
        ext = np.floor((hi - lo) / self.h)
        self.dims = ext.astype(np.int64) + 3
        self.origin = lo - self.h
        d1, d2 = int(self.dims[1]), int(self.dims[2])
        self.strides = np.array([d1 * d2, d2, 1], dtype=np.int64)
        off = [dx * d1 * d2 + dy * d2 - 1 for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
        self.row_off = np.array(off, dtype=np.int64)
        self.keys = np.empty(0, dtype=np.int64)
        self.pos = np.empty((0, 3), dtype=np.float64)
        self.rad = np.empty(0, dtype=np.float64)
        self.ids = np.empty(0, dtype=np.int64)

    def key(self, p):
        c = np.floor((p - self.origin) * (1.0 / self.h)).astype(np.int64)
        np.clip(c, 1, self.dims - 2, out=c)
        return c @ self.strides

    def build(self, p, r, ids):
        k = self.key(p)
        o = np.argsort(k, kind="stable")
        self.keys, self.pos, self.rad, self.ids = k[o], p[o], r[o], ids[o]

    def insert(self, p, r, ids):
        if len(p) == 0:
            return
        if len(self.keys) == 0:
            self.build(p, r, ids)
            return
        k = self.key(p)
        o = np.argsort(k, kind="stable")
        k = k[o]
        at = np.searchsorted(self.keys, k, side="right")
        self.keys = np.insert(self.keys, at, k)
        self.pos = np.insert(self.pos, at, p[o], axis=0)
        self.rad = np.insert(self.rad, at, r[o])
        self.ids = np.insert(self.ids, at, ids[o])

    def _rows(self, starts):
        """First index and count of stored spheres in cells starts..starts+2."""
        ab = np.empty((len(starts), 2), dtype=np.int64)
        ab[:, 0] = starts
        ab[:, 1] = starts + 3
        ab = np.searchsorted(self.keys, ab.ravel(), side="left").reshape(-1, 2)
        return ab[:, 0], ab[:, 1] - ab[:, 0]

    def close_pairs(self, q, qr, scale=1.0):
        """Pairs (query index, stored index) with |q - p| < (qr + r) * scale.

        Yields one (qi, gi, d2, rsum) tuple per chunk of queries; ``gi`` are
        indices into the sorted storage.
        """
        if len(self.keys) == 0 or len(q) == 0:
            return
        nrow = len(self.row_off)
        for s in range(0, len(q), _CHUNK):
            kq = self.key(q[s:s + _CHUNK])
            # sorted queries make the binary searches cache friendly
            o = np.argsort(kq)
            kq = kq[o]
            starts = (self.row_off[:, None] + kq[None, :]).ravel()
            a, cnt = self._rows(starts)
            tot = int(cnt.sum())
            if tot == 0:
                continue
            qi = np.repeat(np.tile(o, nrow), cnt) + s
            gi = np.arange(tot, dtype=np.int64)
            gi += np.repeat(a - (np.cumsum(cnt) - cnt), cnt)
            diff = q[qi] - self.pos[gi]
            d2 = np.einsum("ij,ij->i", diff, diff)
            rsum = qr[qi] + self.rad[gi]
            hit = d2 < (rsum * scale) ** 2
            if np.any(hit):
                yield qi[hit], gi[hit], d2[hit], rsum[hit]

    def any_overlap(self, q, qr):
        """Boolean mask: does query sphere i overlap any stored sphere?

        Rows of cells are searched in stages (own column, then the four
        edge-adjacent columns, then the corners) and a query stops at the
        first stage that finds an overlap; most rejections are cheap.
        """
        bad = np.zeros(len(q), dtype=bool)
        if len(self.keys) == 0 or len(q) == 0:
            return bad
        scale2 = (1.0 + _SAFETY) ** 2
        for s in range(0, len(q), _CHUNK):
            qc, rc = q[s:s + _CHUNK], qr[s:s + _CHUNK]
            kq = self.key(qc)
            o = np.argsort(kq)
            idx = o  # query indices (into the chunk), sorted by key
            kq = kq[o]
            for stage in _STAGES:
                off = self.row_off[stage]
                nrow = len(off)
                starts = (off[:, None] + kq[None, :]).ravel()
                a, cnt = self._rows(starts)
                tot = int(cnt.sum())
                if tot:
                    qi = np.repeat(np.tile(np.arange(len(idx)), nrow), cnt)
                    gi = np.arange(tot, dtype=np.int64)
                    gi += np.repeat(a - (np.cumsum(cnt) - cnt), cnt)
                    qq = idx[qi]
                    diff = qc[qq] - self.pos[gi]
                    d2 = np.einsum("ij,ij->i", diff, diff)
                    rsum = rc[qq] + self.rad[gi]
                    hit = d2 < rsum * rsum * scale2
                    if np.any(hit):
                        hitq = np.zeros(len(idx), dtype=bool)
                        hitq[qi[hit]] = True
                        bad[s + idx[hitq]] = True
                        idx, kq = idx[~hitq], kq[~hitq]
                        if idx.size == 0:
                            break
        return bad


# row stages for _Grid.any_overlap: own column, edge neighbours, corners
_STAGES = (np.array([4]), np.array([1, 3, 5, 7]), np.array([0, 2, 6, 8]))


def _size_classes(r_desc):
    """Split radii sorted in decreasing order into classes spanning <= 2x.

    Returns the list of (start, stop) index ranges.
    """
    n = len(r_desc)
    if n == 0:
        return []
    rmax = r_desc[0]
    lev = np.floor(np.log2(rmax / r_desc)).astype(np.int64)
    lev = np.maximum.accumulate(np.maximum(lev, 0))
    cuts = np.flatnonzero(np.diff(lev)) + 1
    edges = np.concatenate([[0], cuts, [n]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def _self_pairs(p, r, lo, hi, scale):
    """All pairs i < j within one set with |p_i - p_j| < (r_i + r_j) * scale.

    Uses size classes so that polydisperse sets stay efficient.  Returns
    (i, j, d2, rsum) arrays in the caller's indexing.
    """
    n = len(p)
    empty = (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0), np.empty(0))
    if n < 2:
        return empty
    order = np.argsort(-r, kind="stable")
    rs = r[order]
    classes = _size_classes(rs)
    grids = []
    out = []
    for a, b in classes:
        ids = order[a:b]
        g = _Grid(2.0 * rs[a] * scale, lo, hi)
        g.build(p[ids], r[ids], ids)
        for grid in grids + [g]:
            for qi, gi, d2, rsum in grid.close_pairs(p[ids], r[ids], scale):
                i, j = ids[qi], grid.ids[gi]
                keep = i != j
                out.append((i[keep], j[keep], d2[keep], rsum[keep]))
        grids.append(g)
    if not out:
        return empty
    i, j, d2, rsum = (np.concatenate(x) for x in zip(*out))
    lo_ij, hi_ij = np.minimum(i, j), np.maximum(i, j)
    # each pair inside one class is found twice; keep one copy
    key = lo_ij * n + hi_ij
    _, first = np.unique(key, return_index=True)
    return lo_ij[first], hi_ij[first], d2[first], rsum[first]


def overlaps(positions, radii, tol=0.0):
    """Index pairs of overlapping spheres, found with a cell grid (not O(N^2)).

    Parameters
    ----------
    positions : (n, 3) array
        Sphere centres (m).
    radii : (n,) array or float
        Sphere radii (m), finite and > 0.
    tol : float, optional
        Overlaps up to ``tol * min(r_i, r_j)`` are tolerated (>= 0).

    Returns
    -------
    pairs : (k, 2) int64 array
        Pairs ``(i, j)`` with ``i < j`` and overlap
        ``r_i + r_j - |x_i - x_j| > tol * min(r_i, r_j)``, sorted
        lexicographically.  Touching spheres (overlap exactly 0) are not
        reported.

    Raises
    ------
    ValueError
        Bad shapes, non-finite values, non-positive radii or negative tol.
    """
    p, r = _scene(positions, radii)
    tol = _positive(tol, "tol", allow_zero=True)
    if len(p) < 2:
        return np.empty((0, 2), dtype=np.int64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    i, j, d2, rsum = _self_pairs(p, r, lo, hi, 1.0)
    keep = rsum - np.sqrt(d2) > tol * np.minimum(r[i], r[j])
    out = np.stack([i[keep], j[keep]], axis=1).astype(np.int64)
    out = out[np.lexsort((out[:, 1], out[:, 0]))]
    return np.ascontiguousarray(out)


# --------------------------------------------------------------------------
# containers for random sequential addition
# --------------------------------------------------------------------------

def _box(lo, hi):
    lo = _vec3(lo, "lo")
    hi = _vec3(hi, "hi")
    if not np.all(hi > lo):
        raise ValueError(
            f"box needs hi > lo on every axis, got lo={lo.tolist()}, hi={hi.tolist()}"
        )
    return lo, hi


def _shell(r_inner, r_outer):
    ri = _positive(r_inner, "r_inner", allow_zero=True)
    ro = _positive(r_outer, "r_outer")
    if not ro > ri:
        raise ValueError(f"shell needs r_outer > r_inner, got r_inner={ri!r}, r_outer={ro!r}")
    return ri, ro


class _BoxRegion:
    def __init__(self, lo, hi):
        self.lo, self.hi = _box(lo, hi)
        self.volume = float(np.prod(self.hi - self.lo))
        self.bounds = (self.lo, self.hi)

    def check(self, rmax):
        side = float(np.min(self.hi - self.lo))
        if 2 * rmax >= side:
            raise ValueError(
                f"largest radius {rmax!r} m does not fit in the box: the diameter must be "
                f"smaller than the shortest side {side!r} m"
            )

    def sample(self, r, rng):
        u = rng.random((len(r), 3))
        span = (self.hi - self.lo)[None, :] - 2 * r[:, None]
        return self.lo + r[:, None] + u * span


class _CylinderRegion:
    def __init__(self, center, axis, cyl_radius, length):
        self.c = _vec3(center, "center")
        a = _vec3(axis, "axis")
        na = float(np.linalg.norm(a))
        if not na > 0:
            raise ValueError(f"axis must be a non-zero vector, got {a.tolist()}")
        a = a / na
        self.R = _positive(cyl_radius, "cyl_radius")
        self.L = _positive(length, "length")
        e = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = e - np.dot(e, a) * a
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        self.frame = np.stack([e1, e2, a])  # rows: local x, y, axis
        self.volume = math.pi * self.R**2 * self.L
        half = np.abs(a) * self.L / 2 + self.R * np.sqrt(np.clip(1 - a * a, 0, 1))
        self.bounds = (self.c - half, self.c + half)

    def check(self, rmax):
        if rmax >= self.R or 2 * rmax >= self.L:
            raise ValueError(
                f"largest radius {rmax!r} m does not fit in the cylinder: need radius < "
                f"cyl_radius={self.R!r} m and diameter < length={self.L!r} m"
            )

    def sample(self, r, rng):
        m = len(r)
        u = rng.random((m, 3))
        rho = np.sqrt(u[:, 0]) * (self.R - r)
        th = 2 * np.pi * u[:, 1]
        z = (u[:, 2] - 0.5) * (self.L - 2 * r)
        loc = np.stack([rho * np.cos(th), rho * np.sin(th), z], axis=1)
        return self.c + loc @ self.frame


class _ShellRegion:
    def __init__(self, center, r_inner, r_outer):
        self.c = _vec3(center, "center")
        self.ri, self.ro = _shell(r_inner, r_outer)
        self.volume = (4.0 / 3.0) * math.pi * (self.ro**3 - self.ri**3)
        self.bounds = (self.c - self.ro, self.c + self.ro)

    def check(self, rmax):
        if self.ri > 0 and 2 * rmax >= self.ro - self.ri:
            raise ValueError(
                f"largest radius {rmax!r} m does not fit in the shell: the diameter must be "
                f"smaller than r_outer - r_inner = {self.ro - self.ri!r} m"
            )
        if rmax >= self.ro:
            raise ValueError(
                f"largest radius {rmax!r} m does not fit in the ball: must be < "
                f"r_outer={self.ro!r} m"
            )

    def sample(self, r, rng):
        m = len(r)
        a = (self.ri + r) if self.ri > 0 else np.zeros(m)
        b = self.ro - r
        u = rng.random(m)
        rho = np.cbrt(a**3 + u * (b**3 - a**3))
        d = rng.standard_normal((m, 3))
        nd = np.sqrt(np.einsum("ij,ij->i", d, d))
        zero = nd == 0
        if np.any(zero):  # probability ~0, but never divide by zero
            d[zero] = (1.0, 0.0, 0.0)
            nd[zero] = 1.0
        return self.c + d * (rho / nd)[:, None]


def _jammed(n, placed, rs, region, want, what, why):
    got = float(np.sum(sphere_volume(rs[placed]))) / region.volume
    raise ValueError(
        f"random sequential addition placed only {int(placed.sum())} of {n} spheres in the "
        f"{what} ({why}): reached packing fraction {got:.3f} of the requested {want:.3f}; "
        "use a larger container, fewer/smaller spheres, or hidem.packing.lattice for "
        "dense packings"
    )


def _rsa(n, radius, region, rng, max_fraction, what):
    """Random sequential addition of n spheres into ``region``."""
    n = _count(n)
    gen = _rng(rng)
    mf = _positive(max_fraction, "max_fraction")
    if mf >= 1:
        raise ValueError(f"max_fraction must be in (0, 1), got {max_fraction!r}")
    radii = _radii(radius, n, gen)
    if n == 0:
        return np.empty((0, 3)), np.empty(0)
    order = np.argsort(-radii, kind="stable")
    rs = np.ascontiguousarray(radii[order])
    region.check(float(rs[0]))
    want = float(np.sum(sphere_volume(rs))) / region.volume
    if want > mf:
        raise ValueError(
            f"requested packing fraction {want:.3f} of the {what} exceeds max_fraction={mf:.3f}; "
            "random sequential addition cannot reach it (it jams near 0.38, and gets very "
            "slow above ~0.3): use a larger container, fewer/smaller spheres, or "
            "hidem.packing.lattice for dense packings"
        )
    lo, hi = region.bounds
    pos = np.empty((n, 3), dtype=np.float64)
    placed = np.zeros(n, dtype=bool)
    grids = []
    for a, b in _size_classes(rs):
        grid = _Grid(2.0 * rs[a] * (1 + 4 * _SAFETY), lo, hi)
        remaining = np.arange(a, b, dtype=np.int64)
        p_ok = 1.0  # estimated probability that a candidate is free
        idle = 0
        while remaining.size:
            nrem = remaining.size
            if nrem / p_ok > max(_WORK_LIMIT, _WORK_PER_SPHERE * n):
                _jammed(n, placed, rs, region, want, what, "too slow: near jamming")
            m = int(min(_MAX_BATCH, max(1.5 * nrem / p_ok, nrem, _MIN_BATCH)))
            pid = np.resize(remaining, m)
            r = rs[pid]
            cand = region.sample(r, gen)
            live = np.arange(m, dtype=np.int64)
            for g in grids + [grid]:
                bad = g.any_overlap(cand[live], r[live])
                live = live[~bad]
                if live.size == 0:
                    break
            p_ok = max(live.size, 0.5) / m
            if live.size == 0:
                idle += 1
                if idle >= _PATIENCE:
                    _jammed(n, placed, rs, region, want, what, "jammed")
                continue
            idle = 0
            # first surviving candidate of every particle (slots are in order)
            _, first = np.unique(pid[live], return_index=True)
            live = np.sort(live[first])
            # resolve conflicts inside the batch: the later slot loses
            i, j, _, _ = _self_pairs(cand[live], r[live], lo, hi, 1.0 + _SAFETY)
            if i.size:
                lose = np.zeros(live.size, dtype=bool)
                lose[j] = True
                live = live[~lose]
            ids = pid[live]
            pos[ids] = cand[live]
            placed[ids] = True
            grid.insert(cand[live], r[live], ids)
            remaining = remaining[~placed[remaining]]
        grids.append(grid)
    out = np.empty((n, 3), dtype=np.float64)
    out[order] = pos
    return np.ascontiguousarray(out), np.ascontiguousarray(radii.copy())


_RADIUS_DOC = """radius : float, (n,) array, callable or tuple
        Sphere radius (m).  A float gives monodisperse spheres; an array
        gives the radius of each sphere (returned in the same order); a
        callable ``f(n, rng)`` must return n radii; ``("uniform", rmin,
        rmax)`` draws uniformly in [rmin, rmax]; ``("lognormal", median,
        sigma[, rmin, rmax])`` draws ``median * exp(sigma * N(0, 1))``
        clipped to [rmin, rmax] (default ``median * exp(-+3 sigma)``).
        Large spheres are placed first; size ratios of 10 and more work."""

_RSA_RETURNS = """Returns
    -------
    positions : (n, 3) float64 array, C-contiguous
        Sphere centres (m).
    radii : (n,) float64 array
        Sphere radii (m); ``radii[i]`` belongs to ``positions[i]``.

    Raises
    ------
    ValueError
        If n is not an integer >= 0, a radius is not finite and > 0, the
        container is degenerate or too small for the largest sphere, the
        requested packing fraction exceeds ``max_fraction``, or random
        sequential addition jams before all n spheres are placed (the
        message gives the fraction reached; use a larger container or
        ``lattice``)."""


def random_box(n, radius, lo, hi, rng=None, max_fraction=DEFAULT_MAX_FRACTION):
    """Random non-overlapping spheres fully inside the box ``[lo, hi]``.

    Random sequential addition, vectorised in batches and accelerated by a
    sparse cell grid; no two spheres overlap and every sphere lies entirely
    inside the box.  Practical up to a solid fraction of about 0.3.

    Parameters
    ----------
    n : int
        Number of spheres (>= 0).
    {radius}
    lo, hi : sequence of 3 floats
        Lower and upper box corners (m), ``hi > lo``.
    rng : None, int or numpy.random.Generator
        Random source or seed, for reproducibility.
    max_fraction : float
        Refuse requests whose solid fraction (total sphere volume over box
        volume) exceeds this value, in (0, 1).

    {returns}
    """
    return _rsa(n, radius, _BoxRegion(lo, hi), rng, max_fraction, "box")


def random_cylinder(n, radius, center, axis, cyl_radius, length, rng=None,
                    max_fraction=DEFAULT_MAX_FRACTION):
    """Random non-overlapping spheres fully inside a finite cylinder.

    The cylinder has radius ``cyl_radius``, length ``length`` along the
    direction ``axis`` and ``center`` at the midpoint of its axis.  Every
    sphere lies entirely inside (distance to the axis <= cyl_radius - r and
    axial distance to the centre <= length/2 - r).

    Parameters
    ----------
    n : int
        Number of spheres (>= 0).
    {radius}
    center : sequence of 3 floats
        Midpoint of the cylinder axis (m).
    axis : sequence of 3 floats
        Axis direction (any non-zero length).
    cyl_radius, length : float
        Cylinder radius and length (m), finite and > 0.
    rng : None, int or numpy.random.Generator
        Random source or seed, for reproducibility.
    max_fraction : float
        Refuse requests whose solid fraction (relative to the cylinder
        volume) exceeds this value, in (0, 1).

    {returns}
    """
    region = _CylinderRegion(center, axis, cyl_radius, length)
    return _rsa(n, radius, region, rng, max_fraction, "cylinder")


def random_shell(n, radius, center, r_inner, r_outer, rng=None,
                 max_fraction=DEFAULT_MAX_FRACTION):
    """Random non-overlapping spheres fully inside a spherical shell.

    Every sphere of radius r satisfies ``r_inner <= |x - center| - r`` and
    ``|x - center| + r <= r_outer``.  With ``r_inner == 0`` the container is
    the full ball (no inner constraint).  Only occupied grid cells use
    memory, so thin shells with millions of spheres are cheap.

    Parameters
    ----------
    n : int
        Number of spheres (>= 0).
    {radius}
    center : sequence of 3 floats
        Shell centre (m).
    r_inner, r_outer : float
        Inner and outer shell radii (m), ``0 <= r_inner < r_outer``.
    rng : None, int or numpy.random.Generator
        Random source or seed, for reproducibility.
    max_fraction : float
        Refuse requests whose solid fraction (relative to the shell volume)
        exceeds this value, in (0, 1).

    {returns}
    """
    return _rsa(n, radius, _ShellRegion(center, r_inner, r_outer), rng, max_fraction, "shell")


for _f in (random_box, random_cylinder, random_shell):
    _f.__doc__ = _f.__doc__.format(radius=_RADIUS_DOC, returns=_RSA_RETURNS)
del _f


# --------------------------------------------------------------------------
# lattices
# --------------------------------------------------------------------------

_KINDS = ("cubic", "hcp", "fcc")


def lattice(n, radius, origin=(0.0, 0.0, 0.0), spacing=None, shape=None, kind="cubic",
            jitter=0.0, rng=None):
    """n equal spheres on a regular lattice filling a block.

    Sites are filled x fastest, then y, then z, so only the top layer of the
    block may be incomplete.  The spheres lie inside the axis-aligned box
    that starts at ``origin`` (the lowest sphere surfaces are half a gap
    above it).

    Parameters
    ----------
    n : int
        Number of spheres (>= 0).
    radius : float
        Sphere radius (m), finite and > 0.
    origin : sequence of 3 floats
        Lower corner of the block (m).
    spacing : float, optional
        Nearest-neighbour centre distance (m), >= 2 * radius.  Default
        ``2 * radius * (1 + DEFAULT_GAP)``.  ``spacing == 2 * radius`` gives
        touching spheres, whose round-off overlaps (~1e-15 m relative) show
        up in ``overlaps`` unless a small ``tol`` is given.
    shape : (nx, ny, nz) ints, optional
        Sites per axis (positive, ``nx * ny * nz >= n``).  Default: the
        block closest to a cube that holds n sites.  For ``hcp`` / ``fcc``,
        ``nx`` counts spheres along a row (x), ``ny`` rows of the
        triangular layer (y) and ``nz`` layers (z).
    kind : {"cubic", "hcp", "fcc"}
        Simple cubic (fraction 0.524 when touching), or close-packed
        triangular layers stacked ABAB (hcp) or ABC (fcc, the [111]
        direction along z), both 0.740 when touching.
    jitter : float
        In [0, 1]: each centre is displaced uniformly inside a ball of radius
        ``jitter * gap / 2`` with ``gap = spacing - 2 * radius``, so no two
        spheres can ever overlap.
    rng : None, int or numpy.random.Generator
        Random source for the jitter.

    Returns
    -------
    positions : (n, 3) float64 array, C-contiguous
        Sphere centres (m).
    radii : (n,) float64 array
        All equal to ``radius``.

    Raises
    ------
    ValueError
        Bad n, radius, origin, spacing < 2 * radius, shape that is not 3
        positive ints or too small for n, unknown kind, or jitter outside
        [0, 1].
    """
    n = _count(n)
    r = _positive(radius, "radius")
    org = _vec3(origin, "origin")
    if spacing is None:
        a = 2.0 * r * (1.0 + DEFAULT_GAP)
    else:
        a = _positive(spacing, "spacing")
        if a < 2.0 * r:
            raise ValueError(
                f"spacing must be >= 2 * radius = {2.0 * r!r} m (no overlaps), got {spacing!r}"
            )
    if not isinstance(kind, str) or kind.lower() not in _KINDS:
        raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")
    kind = kind.lower()
    try:
        jit = float(jitter)
    except (TypeError, ValueError):
        jit = float("nan")
    if not (0.0 <= jit <= 1.0):
        raise ValueError(f"jitter must be in [0, 1] (fraction of the gap), got {jitter!r}")
    gen = _rng(rng)
    if kind == "cubic":
        step = np.array([a, a, a])
    else:
        step = np.array([a, a * math.sqrt(3.0) / 2.0, a * math.sqrt(2.0 / 3.0)])
    if shape is None:
        dims = _cubeish(n, step)
    else:
        try:
            dims = [int(s) for s in shape]
            ok = len(dims) == 3 and all(d == s and d > 0 for d, s in zip(dims, shape))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"shape must be 3 positive integers (nx, ny, nz), got {shape!r}")
        if dims[0] * dims[1] * dims[2] < n:
            raise ValueError(
                f"shape {tuple(dims)} holds {dims[0] * dims[1] * dims[2]} sites, fewer than n={n}"
            )
    nx, ny, _ = dims
    idx = np.arange(n, dtype=np.int64)
    i = idx % nx
    j = (idx // nx) % ny
    k = idx // (nx * ny)
    pos = np.empty((n, 3), dtype=np.float64)
    pos[:, 0] = i * step[0]
    pos[:, 1] = j * step[1]
    pos[:, 2] = k * step[2]
    if kind != "cubic":
        layer = (k % 2) if kind == "hcp" else (k % 3)
        pos[:, 0] += 0.5 * a * (j % 2) + 0.5 * a * layer
        pos[:, 1] += a * math.sqrt(3.0) / 6.0 * layer
    pos += org + 0.5 * a
    gap = a - 2.0 * r
    if jit > 0 and gap > 0 and n:
        d = gen.standard_normal((n, 3))
        nd = np.linalg.norm(d, axis=1)
        nd[nd == 0] = 1.0
        amp = jit * gap / 2.0 * (1.0 - 1e-9) * np.cbrt(gen.random(n))
        pos += d * (amp / nd)[:, None]
    return np.ascontiguousarray(pos), np.full(n, r, dtype=np.float64)


def _cubeish(n, step):
    """Site counts per axis, product >= n, with a block extent close to a cube."""
    if n == 0:
        return [1, 1, 1]
    side = (n * float(np.prod(step))) ** (1.0 / 3.0)
    dims = [max(1, int(side / s)) for s in step]
    while dims[0] * dims[1] * dims[2] < n:
        ext = [d * s for d, s in zip(dims, step)]
        ax = int(np.argmin(ext))
        dims[ax] += 1
    return dims
