"""Size distributions of sources (issue 20): radii uniform in volume, lognormal
(truncated), or a discrete list with fractions by mass or by number, drawn in the
core from each source's own stream, so that a restart continues bit for bit; the mass
rate still right over >= 1000 insertions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc
from hidem import sources

SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=20.0)
LO, HI = np.zeros(3), np.array([0.1, 0.1, 0.2])
TOP = sources.Box((0.005, 0.005, 0.15), (0.095, 0.095, 0.195))
BOTTOM = sources.Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.02))
R0, R1 = 1.0e-3, 1.5e-3
DISCRETE = ("discrete", [R0, 1.25e-3, R1], [0.2, 0.3, 0.5])
SIZES = {
    "volume": ("volume", R0, R1),
    "lognormal": ("lognormal", 1.2e-3, 0.12, R0, R1),
    "discrete_mass": DISCRETE,
    "discrete_number": DISCRETE + ("number",),
}


def box(gravity=(0, 0, 0)):
    sim = hidem.Simulation(law="linear", dt="auto", skin=5e-4, gravity=gravity)
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    # a few beads at the bottom (the dt estimate needs particles)
    pos, r = hidem.packing.random_box(50, R1, LO, HI * [1, 1, 0.1], rng=0)
    sim.add_particles(pos, r)
    return sim


def mass_of(r):
    return 4 / 3 * math.pi * np.asarray(r) ** 3 * SOFT.density


def _normal_cdf(z):
    return 0.5 * (1 + np.vectorize(math.erf)(np.asarray(z) / math.sqrt(2)))


def _ks(u):
    """Kolmogorov-Smirnov distance of samples u (already mapped through the expected
    CDF) from the uniform law on [0, 1]."""
    u = np.sort(u)
    k = np.arange(1, len(u) + 1)
    return max((k / len(u) - u).max(), (u - (k - 1) / len(u)).max())


@pytest.mark.parametrize("name", list(SIZES))
def test_rate_and_law_over_a_thousand_insertions(name):
    sim = box()
    n0 = sim.n
    rate, stop = 0.6, 0.05
    src = sim.add_source(TOP, rate=rate, radius=SIZES[name], seed=3, stop=stop)
    # past stop: the source has made up what it owed at its last attempts
    sim.run(duration=0.06, progress=False)
    rep = src.report()
    r = sim.radii[n0:]
    assert rep["inserted"] == len(r) >= 1000, rep
    assert rep["failed_attempts"] == 0        # 3 % of the region filled: always room
    # a particle goes in when the mass so far plus its own is within the target: what is
    # owed at the end is less than one of the largest particles
    m_max = float(mass_of(src.sizes.rmax))
    owed = rate * stop - rep["inserted_mass"]
    assert 0 <= owed < m_max, (owed, m_max)
    assert abs(rep["inserted_mass"] - rate * stop) / (rate * stop) < m_max / (rate * stop)
    assert np.isclose(mass_of(r).sum(), rep["inserted_mass"], rtol=1e-12)
    # the radii follow the law: KS distance below its 1 % critical value 1.63 / sqrt(N)
    # (the stream is seeded: the same draws every run, so this is no flaky test; a law
    # drawn wrong, e.g. uniform in radius for "volume", fails it by far at N > 1000)
    z = src.sizes
    assert r.min() >= z.rmin and r.max() <= z.rmax
    crit = 1.63 / math.sqrt(len(r))
    if name == "volume":
        assert _ks((r ** 3 - R0 ** 3) / (R1 ** 3 - R0 ** 3)) < crit
        # and not uniform in radius: the two laws' CDFs differ by up to d0 (~0.1, twice
        # crit), which the sample shows within crit
        x = np.linspace(R0, R1, 1001)
        d0 = np.abs((x ** 3 - R0 ** 3) / (R1 ** 3 - R0 ** 3) - (x - R0) / (R1 - R0)).max()
        assert d0 > 2 * crit
        assert _ks((r - R0) / (R1 - R0)) > d0 - crit
    elif name == "lognormal":
        lo, hi = (math.log(x / z.median) / z.sigma for x in (z.rmin, z.rmax))
        c_lo, c_hi = _normal_cdf(lo), _normal_cdf(hi)
        u = (_normal_cdf(np.log(r / z.median) / z.sigma) - c_lo) / (c_hi - c_lo)
        assert _ks(u) < crit
    else:
        p = z.number_probabilities()
        counts = np.array([(r == x).sum() for x in z.radii])
        assert counts.sum() == len(r)
        # binomial counts within 4 standard deviations of N p
        sd = np.sqrt(len(r) * p * (1 - p))
        assert np.all(np.abs(counts - len(r) * p) < 4 * sd), (counts, len(r) * p)
        if name == "discrete_mass":
            # by mass: the mass fractions inserted are the ones asked for (within the
            # same binomial spread, carried to mass)
            mf = np.array([mass_of(x) * c for x, c in zip(z.radii, counts)])
            mf /= mf.sum()
            assert np.allclose(mf, z.fractions, atol=0.05), mf


def test_a_uniform_source_keeps_its_stream_and_checkpoint_layout(tmp_path):
    """A source of uniform radii draws as before distributions existed (one number per
    radius: the radii are rmin + (rmax - rmin) u) and its checkpoint section has no
    size block (files of the older layout read the same)."""
    sim = box()
    src = sim.add_source(TOP, rate=0.2, radius=R0, radius_max=R1, seed=3, stop=0.02)
    sim.run(duration=0.02, progress=False)
    assert src.report()["inserted"] > 100
    path = hc.write(sim, tmp_path / "u.bin")
    ints = hc.read(path)["sources"]["ints"]
    assert len(ints) == 5 + 2 * 0 + 2 * 0 + 6 * 1
    sim2 = box()
    sim2.add_source(TOP, rate=0.2, radius=("uniform", R0, R1), seed=3, stop=0.02)
    sim2.run(duration=0.02, progress=False)
    assert np.array_equal(sim.radii, sim2.radii)


@pytest.mark.parametrize("name", ["lognormal", "discrete_mass"])
def test_restart_mid_insertion_is_bit_identical(tmp_path, name):
    def make():
        sim = box(gravity=(0, 0, -9.81))
        sim.add_source(TOP, rate=0.3, radius=SIZES[name], seed=11, velocity=(0, 0, -0.5),
                       stop=0.2)
        sim.add_sink(BOTTOM)
        return sim
    a = make()
    a.run(duration=0.02, progress=False)
    path = hc.write(a, tmp_path / "mid.bin")
    n_mid = a.n
    a.run(duration=0.02, progress=False)
    b = hc.restart(path)
    b.run(duration=0.02, progress=False)
    assert a.n == b.n > n_mid
    for key in ("positions", "velocities", "radii", "ids"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.energies() == b.energies()
    # the size block goes through HDF5 and back unchanged
    back = hc.from_hdf5(hc.to_hdf5(path, tmp_path / "c.h5"), tmp_path / "c2.bin")
    assert back.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("radius,kw,words", [
    (("gamma", R0, R1), {}, "must be one of"),
    (("volume", R1, R0), {}, "rmax"),
    (("volume", R0), {}, "exactly 2 numbers"),
    (("lognormal", 1.2e-3, -0.1), {}, "sigma"),
    (("lognormal", 2e-3, 0.1, R0, R1), {}, "rmin <= median <= rmax"),
    (("lognormal", 1.0e-3, 1.0, 1.0e-3, 1.0001e-3), {}, "give a window"),
    (("discrete", [R0, R1], [0.5]), {}, "as many"),
    (("discrete", [R0, -R1], [0.5, 0.5]), {}, "finite and > 0"),
    (("discrete", [R0, R1], [0.0, 0.0]), {}, "not all 0"),
    (("discrete", [R0, R1], [0.5, 0.5], "volume"), {}, "'mass' or 'number'"),
    (("discrete", [R0] * 17, [1.0] * 17), {}, "1 to 16 radii"),
    (("volume", R0, R1), {"radius_max": R1}, "radius_max goes with a number"),
    (("discrete", [R0, 0.05], [0.5, 0.5]), {}, "larger than the box region"),
])
def test_bad_size_distributions_are_refused_with_nothing_changed(radius, kw, words):
    sim = box()
    with pytest.raises(ValueError, match=words):
        sim.add_source(TOP, rate=0.1, radius=radius, **kw)
    assert sources.exchange_report(sim)["sources"] == [] and sim._sources == []
