"""Tests for hidem.packing (pure numpy; no compiled code needed)."""

import importlib.util
import inspect
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st


def _load():
    try:
        import hidem.packing as mod  # noqa: PLC0415
        return mod
    except Exception:  # package __init__ may need the compiled core
        path = pathlib.Path(__file__).resolve().parents[1] / "hidem" / "packing.py"
        spec = importlib.util.spec_from_file_location("hidem_packing_standalone", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod


pk = _load()


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def brute_pairs(p, r, tol=0.0):
    """O(N^2) reference: pairs i<j with r_i + r_j - d > tol * min(r_i, r_j)."""
    p = np.asarray(p, float)
    r = np.broadcast_to(np.asarray(r, float), (len(p),))
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    ov = r[:, None] + r[None, :] - d
    thr = tol * np.minimum(r[:, None], r[None, :])
    i, j = np.nonzero(np.triu(ov > thr, k=1))
    return np.stack([i, j], axis=1)


def check_arrays(p, r, n):
    assert p.shape == (n, 3) and r.shape == (n,)
    assert p.dtype == np.float64 and r.dtype == np.float64
    assert p.flags.c_contiguous and r.flags.c_contiguous
    assert np.all(np.isfinite(p)) and np.all(r > 0)


def no_overlap(p, r):
    if len(p) <= 3000:
        assert len(brute_pairs(p, r)) == 0
    assert len(pk.overlaps(p, r)) == 0


def inside_box(p, r, lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    assert np.all(p - r[:, None] >= lo) and np.all(p + r[:, None] <= hi)


def inside_cylinder(p, r, c, a, R, L):
    a = np.asarray(a, float) / np.linalg.norm(a)
    d = p - np.asarray(c, float)
    z = d @ a
    rho = np.linalg.norm(d - z[:, None] * a, axis=1)
    assert np.all(rho + r <= R * (1 + 1e-12))
    assert np.all(np.abs(z) + r <= L / 2 * (1 + 1e-12))


def inside_shell(p, r, c, ri, ro):
    d = np.linalg.norm(p - np.asarray(c, float), axis=1)
    if ri > 0:
        assert np.all(d - r >= ri * (1 - 1e-12))
    assert np.all(d + r <= ro * (1 + 1e-12))


def box_for(n, r, phi):
    """Cube side so that n spheres of radius r give solid fraction phi."""
    return (n * 4.0 / 3.0 * math.pi * r**3 / phi) ** (1.0 / 3.0)


# --------------------------------------------------------------------------
# API surface
# --------------------------------------------------------------------------

def test_public_api_documented():
    for name in pk.__all__:
        obj = getattr(pk, name)
        if callable(obj):
            assert inspect.getdoc(obj), name


# --------------------------------------------------------------------------
# lattice
# --------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["cubic", "hcp", "fcc"])
@pytest.mark.parametrize("jitter", [0.0, 0.5, 1.0])
def test_lattice_no_overlap_and_layout(kind, jitter):
    n, r = 500, 0.01
    p, rr = pk.lattice(n, r, origin=(1.0, -2.0, 0.5), kind=kind, jitter=jitter, rng=3)
    check_arrays(p, rr, n)
    assert np.all(rr == r)
    no_overlap(p, rr)
    # the spheres lie above the origin corner
    assert np.all(p - r >= np.array([1.0, -2.0, 0.5]) - 1e-15)
    if jitter == 0.0:
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
        np.fill_diagonal(d, np.inf)
        assert d.min() == pytest.approx(2 * r * (1 + pk.DEFAULT_GAP), rel=1e-9)


@pytest.mark.parametrize("kind", ["hcp", "fcc"])
def test_lattice_close_packed_coordination(kind):
    p, _ = pk.lattice(8 * 8 * 8, 0.5, spacing=1.0, shape=(8, 8, 8), kind=kind)
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    assert d.min() == pytest.approx(1.0, rel=1e-12)
    coord = (np.abs(d - 1.0) < 1e-9).sum(1)
    assert coord.max() == 12  # interior spheres touch 12 neighbours


def test_lattice_block_is_cubeish_and_shape_respected():
    p, _ = pk.lattice(1000, 0.5, spacing=1.0)
    ext = p.max(0) - p.min(0)
    assert np.allclose(ext, 9.0)
    p, _ = pk.lattice(10, 0.5, spacing=1.0, shape=(10, 1, 1))
    assert np.allclose(p[:, 1:], 0.5) and np.allclose(np.diff(p[:, 0]), 1.0)
    p, _ = pk.lattice(7, 0.5, spacing=1.0, shape=(2, 2, 2))
    assert len(p) == 7
    p, r = pk.lattice(0, 0.5)
    check_arrays(p, r, 0)


def test_lattice_jitter_reproducible():
    a = pk.lattice(100, 0.1, jitter=0.8, rng=11)[0]
    b = pk.lattice(100, 0.1, jitter=0.8, rng=np.random.default_rng(11))[0]
    c = pk.lattice(100, 0.1, jitter=0.8, rng=12)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n=-1, radius=1.0), r"n must be an integer >= 0, got -1"),
        (dict(n=2.5, radius=1.0), r"n must be an integer >= 0, got 2.5"),
        (dict(n=10, radius=-1.0), r"radius must be finite and > 0, got -1.0"),
        (dict(n=10, radius=float("nan")), r"radius must be finite and > 0, got nan"),
        (dict(n=10, radius=1.0, spacing=1.5), r"spacing must be >= 2 \* radius"),
        (dict(n=10, radius=1.0, shape=(2, 2, 2)), r"holds 8 sites, fewer than n=10"),
        (dict(n=10, radius=1.0, shape=(2, -2, 2)), r"shape must be 3 positive integers"),
        (dict(n=10, radius=1.0, kind="bcc"), r"kind must be one of"),
        (dict(n=10, radius=1.0, jitter=1.5), r"jitter must be in \[0, 1\]"),
        (dict(n=10, radius=1.0, origin=(0, 0)), r"origin must be a sequence of 3"),
    ],
)
def test_lattice_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pk.lattice(**kwargs)


# --------------------------------------------------------------------------
# random_box
# --------------------------------------------------------------------------

def test_random_box_small_bruteforce():
    n, r = 300, 0.02
    L = box_for(n, r, 0.2)
    lo, hi = (-0.3, 1.0, 2.0), (-0.3 + L, 1.0 + L, 2.0 + L)
    p, rr = pk.random_box(n, r, lo, hi, rng=1)
    check_arrays(p, rr, n)
    assert len(brute_pairs(p, rr)) == 0
    inside_box(p, rr, lo, hi)


def test_random_box_reproducible():
    args = (400, 0.01, (0, 0, 0), (0.3, 0.3, 0.3))
    a = pk.random_box(*args, rng=5)[0]
    b = pk.random_box(*args, rng=np.random.default_rng(5))[0]
    c = pk.random_box(*args, rng=6)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_random_box_fraction_025():
    n, r = 20000, 1e-3
    L = box_for(n, r, 0.25)
    p, rr = pk.random_box(n, r, (0, 0, 0), (L, L, L), rng=2)
    check_arrays(p, rr, n)
    no_overlap(p, rr)
    inside_box(p, rr, (0, 0, 0), (L, L, L))
    assert pk.packing_fraction(p, rr, L**3) == pytest.approx(0.25)


def test_random_box_tiny_and_sparse():
    p, r = pk.random_box(0, 1.0, (0, 0, 0), (1, 1, 1))
    check_arrays(p, r, 0)
    p, r = pk.random_box(1, 0.1, (0, 0, 0), (1, 1, 1), rng=0)
    check_arrays(p, r, 1)
    inside_box(p, r, (0, 0, 0), (1, 1, 1))
    # tiny spheres in a huge box: the grid must not blow up
    p, r = pk.random_box(50, 1e-9, (0, 0, 0), (10, 10, 10), rng=0)
    check_arrays(p, r, 50)
    inside_box(p, r, (0, 0, 0), (10, 10, 10))


@pytest.mark.parametrize("phi", [0.1, 0.25])
def test_random_box_polydisperse_ratio_10(phi):
    rng = np.random.default_rng(4)
    n = 6000
    radii = rng.uniform(0.1, 1.0, n)
    radii[:3] = 1.0
    radii[3:6] = 0.1
    L = (pk.sphere_volume(radii).sum() / phi) ** (1 / 3)
    p, rr = pk.random_box(n, radii, (0, 0, 0), (L, L, L), rng=4)
    check_arrays(p, rr, n)
    assert np.array_equal(rr, radii)  # radii stay in the caller's order
    no_overlap(p, rr)
    inside_box(p, rr, (0, 0, 0), (L, L, L))


def test_random_box_bimodal_ratio_10():
    radii = np.concatenate([np.full(40, 10.0), np.full(8000, 1.0)])
    L = (pk.sphere_volume(radii).sum() / 0.25) ** (1 / 3)
    p, rr = pk.random_box(len(radii), radii, (0, 0, 0), (L, L, L), rng=8)
    no_overlap(p, rr)
    inside_box(p, rr, (0, 0, 0), (L, L, L))


def test_random_box_radius_specs():
    lo, hi = (0, 0, 0), (1, 1, 1)
    p, r = pk.random_box(2000, ("uniform", 0.005, 0.02), lo, hi, rng=1)
    assert r.min() >= 0.005 and r.max() <= 0.02 and np.ptp(r) > 0
    no_overlap(p, r)
    p, r = pk.random_box(2000, ("lognormal", 0.01, 0.3), lo, hi, rng=1)
    assert np.all(r >= 0.01 * math.exp(-0.9) - 1e-15) and np.all(r <= 0.01 * math.exp(0.9) + 1e-15)
    no_overlap(p, r)
    p, r = pk.random_box(2000, ("lognormal", 0.01, 0.5, 0.008, 0.012), lo, hi, rng=1)
    assert r.min() >= 0.008 and r.max() <= 0.012
    p, r = pk.random_box(500, lambda k, g: g.uniform(0.01, 0.02, k), lo, hi, rng=1)
    check_arrays(p, r, 500)
    no_overlap(p, r)
    a = pk.random_box(300, ("uniform", 0.01, 0.02), lo, hi, rng=9)
    b = pk.random_box(300, ("uniform", 0.01, 0.02), lo, hi, rng=9)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((-1, 0.1), {}, r"n must be an integer >= 0, got -1"),
        ((True, 0.1), {}, r"n must be an integer >= 0"),
        ((10, -1.0), {}, r"radius must be finite and > 0, got -1.0"),
        ((10, float("nan")), {}, r"radius must be finite and > 0, got nan"),
        ((10, float("inf")), {}, r"radius must be finite and > 0, got inf"),
        ((3, [0.1, -0.1, 0.1]), {},
         r"radius must be finite and > 0 everywhere, got -0.1 at index 1"),
        ((3, [0.1, 0.1]), {}, r"radius must have shape \(n,\) = \(3,\), got shape \(2,\)"),
        ((3, ("uniform", 0.2, 0.1)), {}, r"rmin <= rmax"),
        ((3, ("gamma", 0.2, 0.1)), {}, r"must be 'uniform' or 'lognormal'"),
        ((3, "big"), {}, r"radius must be"),
        ((3, 0.6), {}, r"does not fit in the box"),
        ((10, 0.1), dict(hi=(1, 0, 1)), r"box needs hi > lo"),
        ((10, 0.1), dict(hi=(1, 1)), r"hi must be a sequence of 3 finite numbers"),
        ((10, 0.1), dict(rng="seed"), r"rng must be None"),
        ((10, 0.1), dict(max_fraction=1.5), r"max_fraction must be in \(0, 1\)"),
    ],
)
def test_random_box_errors(args, kwargs, match):
    kw = dict(lo=(0, 0, 0), hi=(1, 1, 1))
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pk.random_box(*args, **kw)


def test_random_box_impossible_fraction_precheck():
    n, r = 1000, 0.05
    L = box_for(n, r, 0.5)
    with pytest.raises(ValueError) as e:
        pk.random_box(n, r, (0, 0, 0), (L, L, L))
    msg = str(e.value)
    assert "0.500" in msg and "max_fraction" in msg and "lattice" in msg and "larger" in msg


def test_random_box_jams_with_clear_message():
    n, r = 300, 1.0
    L = box_for(n, r, 0.5)
    with pytest.raises(ValueError) as e:
        pk.random_box(n, r, (0, 0, 0), (L, L, L), rng=1, max_fraction=0.9)
    msg = str(e.value)
    assert "placed only" in msg and "reached packing fraction" in msg and "lattice" in msg
    got = float(msg.split("reached packing fraction ")[1].split()[0])
    assert 0.2 < got < 0.4


# --------------------------------------------------------------------------
# random_cylinder / random_shell
# --------------------------------------------------------------------------

@pytest.mark.parametrize("axis", [(0, 0, 1), (1, 1, 0), (0.3, -0.2, 0.9)])
def test_random_cylinder(axis):
    c, R, L = (1.0, 2.0, -3.0), 0.1, 0.5
    n, r = 2000, 0.004
    p, rr = pk.random_cylinder(n, r, c, axis, R, L, rng=3)
    check_arrays(p, rr, n)
    no_overlap(p, rr)
    inside_cylinder(p, rr, c, axis, R, L)
    assert pk.packing_fraction(p, rr, pk.cylinder_volume(R, L)) == pytest.approx(
        n * pk.sphere_volume(r) / (math.pi * R * R * L))


def test_random_cylinder_polydisperse_and_reproducible():
    args = (3000, ("uniform", 0.001, 0.01), (0, 0, 0), (1, 0, 0), 0.1, 0.4)
    p, r = pk.random_cylinder(*args, rng=7)
    no_overlap(p, r)
    inside_cylinder(p, r, (0, 0, 0), (1, 0, 0), 0.1, 0.4)
    assert np.array_equal(p, pk.random_cylinder(*args, rng=7)[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(axis=(0, 0, 0)), r"axis must be a non-zero vector"),
        (dict(cyl_radius=-1.0), r"cyl_radius must be finite and > 0, got -1.0"),
        (dict(length=0.0), r"length must be finite and > 0, got 0.0"),
        (dict(center=(0, 0, float("nan"))), r"center must be a sequence of 3 finite"),
        (dict(radius=0.2), r"does not fit in the cylinder"),
    ],
)
def test_random_cylinder_errors(kwargs, match):
    kw = dict(n=10, radius=0.01, center=(0, 0, 0), axis=(0, 0, 1), cyl_radius=0.1, length=1.0)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pk.random_cylinder(**kw)


def test_random_shell_thin():
    ri = 1.0
    n = 20000
    r = 0.01
    ro = ri + 6 * r
    p, rr = pk.random_shell(n, r, (0.5, 0.0, -1.0), ri, ro, rng=2)
    check_arrays(p, rr, n)
    no_overlap(p, rr)
    inside_shell(p, rr, (0.5, 0.0, -1.0), ri, ro)


def test_random_shell_ball_and_polydisperse():
    p, r = pk.random_shell(1500, ("uniform", 0.005, 0.05), (0, 0, 0), 0.0, 0.6, rng=1)
    no_overlap(p, r)
    inside_shell(p, r, (0, 0, 0), 0.0, 0.6)
    # a full ball may hold a sphere at its centre region
    assert np.linalg.norm(p, axis=1).min() < 0.3


def test_random_shell_reproducible():
    a = pk.random_shell(500, 0.01, (0, 0, 0), 0.5, 0.6, rng=4)[0]
    b = pk.random_shell(500, 0.01, (0, 0, 0), 0.5, 0.6, rng=4)[0]
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(r_inner=-0.1), r"r_inner must be finite and >= 0, got -0.1"),
        (dict(r_outer=0.4), r"shell needs r_outer > r_inner"),
        (dict(radius=0.06), r"does not fit in the shell"),
        (dict(n=-3), r"n must be an integer >= 0, got -3"),
        (dict(n=100000), r"exceeds max_fraction"),
    ],
)
def test_random_shell_errors(kwargs, match):
    kw = dict(n=10, radius=0.01, center=(0, 0, 0), r_inner=0.5, r_outer=0.6)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pk.random_shell(**kw)


# --------------------------------------------------------------------------
# overlaps / packing_fraction / volumes
# --------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 60),
    seed=st.integers(0, 2**32 - 1),
    ratio=st.sampled_from([1.0, 3.0, 10.0, 30.0]),
    side=st.floats(0.5, 20.0),
    tol=st.sampled_from([0.0, 0.01, 0.3]),
)
def test_overlaps_matches_bruteforce(n, seed, ratio, side, tol):
    g = np.random.default_rng(seed)
    p = g.uniform(-side / 2, side / 2, (n, 3)) + g.normal(0, 100)
    r = g.uniform(1.0, ratio, n) * 0.5
    got = pk.overlaps(p, r, tol=tol)
    assert got.dtype == np.int64 and got.shape[1:] == (2,) and got.flags.c_contiguous
    assert np.array_equal(got, brute_pairs(p, r, tol))


def test_overlaps_known_cases():
    p = np.array([[0.0, 0, 0], [1.9, 0, 0], [4.0, 0, 0], [6.0, 0, 0], [20, 0, 0]])
    assert pk.overlaps(p, 1.0).tolist() == [[0, 1]]  # 2-3 touch exactly: not reported
    assert pk.overlaps(p, 1.0, tol=0.2).tolist() == []
    assert pk.overlaps(p[:1], 1.0).shape == (0, 2)
    with pytest.raises(ValueError, match=r"positions must have shape \(n, 3\)"):
        pk.overlaps(np.zeros((3, 2)), 1.0)
    with pytest.raises(ValueError, match=r"radii must be finite and > 0 everywhere"):
        pk.overlaps(p, [1, 1, 0, 1, 1])
    with pytest.raises(ValueError, match=r"tol must be finite and >= 0"):
        pk.overlaps(p, 1.0, tol=-1)


def test_packing_fraction_and_volumes():
    p, r = pk.lattice(1000, 0.5, spacing=1.0, kind="cubic")
    assert pk.packing_fraction(p, r, 1000.0) == pytest.approx(math.pi / 6)
    assert pk.box_volume((0, 0, 0), (1, 2, 3)) == pytest.approx(6.0)
    assert pk.cylinder_volume(1.0, 2.0) == pytest.approx(2 * math.pi)
    assert pk.shell_volume(1.0, 2.0) == pytest.approx(4 / 3 * math.pi * 7)
    assert pk.sphere_volume(1.0) == pytest.approx(4 / 3 * math.pi)
    with pytest.raises(ValueError, match=r"volume must be finite and > 0, got 0"):
        pk.packing_fraction(p, r, 0)
    with pytest.raises(ValueError, match=r"box needs hi > lo"):
        pk.box_volume((0, 0, 0), (1, 0, 1))


# --------------------------------------------------------------------------
# performance (slow)
# --------------------------------------------------------------------------

@pytest.mark.slow
def test_random_box_1e5_fraction_025():
    n, r = 100_000, 1e-3
    L = box_for(n, r, 0.25)
    p, rr = pk.random_box(n, r, (0, 0, 0), (L, L, L), rng=1)
    check_arrays(p, rr, n)
    assert len(pk.overlaps(p, rr)) == 0
    inside_box(p, rr, (0, 0, 0), (L, L, L))


@pytest.mark.slow
def test_random_shell_1e6_thin():
    n, phi, r = 1_000_000, 0.25, 1e-3
    for _ in range(100):  # radius giving fraction phi in the shell [1, 1 + 6r]
        r = (phi * ((1 + 6 * r) ** 3 - 1) / n) ** (1 / 3)
    p, rr = pk.random_shell(n, r, (0, 0, 0), 1.0, 1.0 + 6 * r, rng=1)
    check_arrays(p, rr, n)
    assert len(pk.overlaps(p, rr)) == 0
    inside_shell(p, rr, (0, 0, 0), 1.0, 1.0 + 6 * r)
    assert pk.packing_fraction(p, rr, pk.shell_volume(1.0, 1.0 + 6 * r)) == pytest.approx(phi)
