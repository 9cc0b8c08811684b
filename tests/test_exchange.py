"""Sinks and sources (issue 20): particles inserted at a requested rate or count, never
overlapping anything at insertion, a shortfall carried; removed in a sink with their
cards, the others keeping their ids; mass recycled from a sink to a source; the energy
they bring and take booked; a restart in the middle of insertion bit for bit; division,
threads and sorting with a changing particle count.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc
from hidem import sources
from hidem.io.program import read_snapshot, run_program

#: a soft linear material: dt ~ 1e-4 s for beads of 1-1.5 mm
SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=20.0)
LO, HI = np.zeros(3), np.array([0.1, 0.1, 0.2])
TOP = sources.Box((0.005, 0.005, 0.15), (0.095, 0.095, 0.195))
BOTTOM = sources.Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.02))
R0, R1 = 1.0e-3, 1.5e-3


def box(gravity=(0, 0, -9.81), regions=(1, 1, 1), threads=1, sort_every=1000):
    sim = hidem.Simulation(law="linear", dt="auto", skin=5e-4, gravity=gravity,
                           regions=regions, threads=threads, sort_every=sort_every)
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    return sim


def mass_of(r):
    return 4 / 3 * math.pi * np.asarray(r) ** 3 * SOFT.density


def test_rate_over_a_thousand_insertions():
    sim = box()
    # a pile to start with (the dt estimate needs particles)
    pos, r = hidem.packing.random_box(50, R1, LO, HI * [1, 1, 0.1], rng=0)
    sim.add_particles(pos, r)
    rate, stop = 0.5, 0.05
    src = sim.add_source(TOP, rate=rate, radius=R0, radius_max=R1,
                         velocity=(0, 0, -0.5), seed=3, stop=stop)
    sim.run(duration=0.06, progress=False)
    rep = src.report()
    target = rate * stop
    assert rep["inserted"] >= 1000
    assert rep["target"] == pytest.approx(target, rel=1e-12)
    # the source inserts while the next sphere fits under the target: it lags by less
    # than the largest sphere's mass, never overshoots
    mmax = mass_of(R1)
    assert 0 <= target - rep["inserted_mass"] < mmax, rep
    assert abs(rep["inserted_mass"] - target) / target < 2e-3
    assert sim.n == 50 + rep["inserted"]
    assert np.isclose(sim.masses.sum(), mass_of(r).sum() + rep["inserted_mass"], rtol=1e-12)
    # radii in [R0, R1], ids unique
    rr = sim.radii
    assert rr.min() >= R0 and rr.max() <= R1
    assert len(np.unique(sim.ids)) == sim.n


def _gaps(sim):
    """Smallest surface gap between any two particles and to the box faces [m]."""
    x, r = sim.positions, sim.radii
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2) - (r[:, None] + r[None, :])
    np.fill_diagonal(d, np.inf)
    walls = np.minimum((x - r[:, None] - LO).min(), (HI - x - r[:, None]).min())
    return d.min(), walls


def test_insertion_never_overlaps():
    """No gravity, inserted at rest: the particles never move, so any overlap would be
    one made at insertion. A count of 600 into a box already holding particles."""
    sim = box(gravity=(0, 0, 0))
    pos, r = hidem.packing.random_box(100, R1, TOP.lo, TOP.hi, rng=1)
    sim.add_particles(pos, r)
    src = sim.add_source(TOP, count=600, radius=R0, radius_max=R1, seed=5, stop=0.02)
    sim.run(duration=0.03, progress=False)
    assert src.report()["inserted"] == 600
    gp, gw = _gaps(sim)
    assert gp > 0 and gw > 0, (gp, gw)
    assert sim.energies()["elastic"] == 0.0


def test_a_full_region_carries_its_shortfall():
    sim = box(gravity=(0, 0, 0))
    small = sources.Box((0.04, 0.04, 0.1), (0.046, 0.046, 0.106))   # room for a few
    src = sim.add_source(small, rate=1.0, radius=R0, seed=0)   # no stop: not checked
    pos, r = hidem.packing.random_box(5, R1, LO, HI * [1, 1, 0.3], rng=0)
    sim.add_particles(pos, r)
    sim.run(duration=0.01, progress=False)
    rep = src.report()
    assert rep["failed_attempts"] > 0
    assert rep["shortfall"] > 0.9 * 1.0 * 0.01    # almost all of 10 g could not fit
    gp, gw = _gaps(sim)
    assert gp > 0


def test_sink_removes_with_cards_and_keeps_ids():
    sim = box()
    pos, r = hidem.packing.random_box(400, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.5], rng=2)
    sim.add_particles(pos, r)
    m0 = sim.masses.sum()
    ids0 = dict(zip(sim.ids.tolist(), sim.radii.tolist()))
    sk = sim.add_sink(BOTTOM)
    sim.run(duration=0.08, progress=False)
    rep = sk.report()
    assert 20 < rep["removed"] < 300
    assert sim.n == 400 - rep["removed"]
    # every survivor keeps its id and radius; no centre in the sink after the rebuild
    assert all(ids0[i] == rr for i, rr in zip(sim.ids.tolist(), sim.radii.tolist()))
    assert np.isclose(sim.masses.sum() + rep["removed_mass"], m0, rtol=1e-12)
    # the cards name only particles that exist (a removed particle took its cards),
    # and the contacts found from them are those of a fresh search
    pairs, _ = sim.cards()
    assert pairs[:, 0].max() < sim.n and pairs[:, 1].max() < sim.n
    # a centre in the sink at the end of a step is gone after the next step's rebuild
    inside = set(sim.ids[BOTTOM.contains(sim.positions)].tolist())
    sim.run(steps=2, progress=False)
    assert not inside & set(sim.ids.tolist())
    e = sim.energies()
    assert e["exchange_work"] < 0      # kinetic and potential energy left with them


def test_recycling_keeps_the_mass():
    sim = box()
    pos, r = hidem.packing.random_box(300, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.6], rng=4)
    sim.add_particles(pos, r)
    m0 = sim.masses.sum()
    eps = 1e-12   # a vanishing own rate: the source inserts only what the sink recycles
    src = sim.add_source(TOP, rate=eps, radius=R0, radius_max=R1, seed=9,
                         velocity=(0, 0, -0.3))
    sk = sim.add_sink(BOTTOM, recycle_to=src)
    masses = []
    for _ in range(10):
        sim.run(duration=0.02, progress=False)
        rs = src.report()
        # in the shell of the box now, plus what is owed to the source (removed, not yet
        # reinserted: less than one sphere's mass when the source has room)
        owed = rs["target"] - rs["inserted_mass"]
        masses.append(sim.masses.sum() + owed - eps * sim.time)
        assert -1e-15 <= owed
    assert sk.report()["removed"] > 20 and src.report()["inserted"] > 20
    # the sums of a few hundred masses: round-off only
    err = np.abs(np.array(masses) - m0).max() / m0
    assert err < 1e-12, err
    # what is in the box lags by what was removed since the source's last attempt (at
    # most 20 steps ago) and less than one sphere: a few spheres of ~300
    assert m0 - sim.masses.sum() < 0.02 * m0


def test_energy_ledger_closes_with_exchange():
    sim = box()
    pos, r = hidem.packing.random_box(200, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.5], rng=6)
    sim.add_particles(pos, r)
    src = sim.add_source(TOP, rate=0.1, radius=R0, radius_max=R1, seed=1,
                         velocity=(0, 0, -0.5), stop=0.05)
    sim.add_sink(BOTTOM)
    sim.run(steps=1, progress=False)
    pe0 = sim.energies()["potential"]
    sim.run(duration=0.1, progress=False)
    e = sim.energies()
    flow = abs(e["exchange_work"]) + e["damping"] + abs(e["friction"]) \
        + abs(e["potential"] - pe0)
    assert abs(e["closure_error"]) < 1e-3 * flow, (e, flow)


def test_restart_in_the_middle_of_insertion_is_bit_identical(tmp_path):
    def make():
        sim = box()
        pos, r = hidem.packing.random_box(60, R1, LO, HI * [1, 1, 0.1], rng=0)
        sim.add_particles(pos, r)
        src = sim.add_source(TOP, rate=0.3, radius=R0, radius_max=R1, seed=11,
                             velocity=(0, 0, -0.5), stop=0.2)
        sim.add_sink(BOTTOM, recycle_to=None)
        return sim
    a = make()
    a.run(duration=0.02, progress=False)
    path = hc.write(a, tmp_path / "mid.bin")
    n_mid = a.n
    a.run(duration=0.02, progress=False)
    b = hc.restart(path)
    assert b.n == n_mid
    b.run(duration=0.02, progress=False)
    assert a.n == b.n > n_mid
    for key in ("positions", "velocities", "angular_velocities", "radii", "ids"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.energies() == b.energies()
    assert sources.exchange_report(a) == sources.exchange_report(b)
    # the standalone program continues the same checkpoint bit for bit too
    nml = hc.write_restart_input(path, tmp_path / "prog", a.step - hc.info(path)["step"])
    snap = read_snapshot(run_program(nml, timeout=300).final)
    assert snap["step"] == a.step
    for k, key in (("position", "positions"), ("velocity", "velocities")):
        assert np.array_equal(snap[k], getattr(a, key)), k


@pytest.mark.parametrize("kw", [dict(regions=(2, 2, 1), threads=1),
                                dict(regions=(2, 2, 1), threads=2),
                                dict(sort_every=20)])
def test_changing_count_with_division_threads_and_sorting(kw):
    def run(**k):
        sim = box(**k)
        pos, r = hidem.packing.random_box(200, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.5],
                                          rng=8)
        sim.add_particles(pos, r)
        sim.add_source(TOP, rate=0.2, radius=R0, radius_max=R1, seed=2,
                       velocity=(0, 0, -0.5), stop=0.05)
        sim.add_sink(BOTTOM)
        sim.run(duration=0.08, progress=False)
        return sim
    ref = run()
    sim = run(**kw)
    rep, rep_ref = sources.exchange_report(sim), sources.exchange_report(ref)
    assert rep["sources"][0]["inserted"] > 100 and rep["sinks"][0]["removed"] > 10
    # the same particles in and out (membership is decided on positions that differ
    # only by the round-off of other summation orders)
    assert abs(sim.n - ref.n) <= 3
    e = sim.energies()
    assert abs(e["closure_error"]) < 1e-3 * (abs(e["exchange_work"]) + e["damping"]
                                             + abs(e["friction"]) + 1e-12)
    if kw.get("threads") == 2:
        one = run(regions=(2, 2, 1), threads=1)
        assert np.array_equal(one.positions, sim.positions)


def test_scalar_kernel_with_a_changing_count():
    sim = box()
    sim.kernel = "scalar"
    pos, r = hidem.packing.random_box(100, R1, LO + [0, 0, 0.03], HI * [1, 1, 0.5], rng=8)
    sim.add_particles(pos, r)
    src = sim.add_source(TOP, rate=0.2, radius=R0, seed=2, velocity=(0, 0, -0.5),
                         stop=0.03)
    sk = sim.add_sink(BOTTOM)
    sim.run(duration=0.06, progress=False)
    assert src.report()["inserted"] > 50 and sk.report()["removed"] > 5


# ---- bad input -------------------------------------------------------------------

@pytest.mark.parametrize("kw,words", [
    (dict(rate=0.1, count=10, radius=R0), "exactly one"),
    (dict(rate=0.1), "radius"),
    (dict(rate=-1.0, radius=R0), "rate"),
    (dict(rate=0.1, radius=0.05), "larger than the box region"),
    (dict(rate=1e3, radius=R0, stop=1.0), "holds at most"),
    (dict(count=10 ** 7, radius=R0, stop=1.0), "holds at most"),
    (dict(count=10, radius=R0), "finite stop"),
    (dict(rate=0.1, radius=R0, radius_max=R0 / 2), "radius_max"),
    (dict(rate=0.1, radius=R0, material=3), "does not exist"),
    (dict(rate=0.1, radius=R0, start=1.0, stop=0.5), "stop"),
    (dict(rate=0.1, radius=R0, velocity=(0, math.nan, 0)), "not finite"),
])
def test_bad_sources_are_refused_with_nothing_changed(kw, words):
    sim = box()
    with pytest.raises(ValueError, match=words):
        sim.add_source(TOP, **kw)
    assert sources.exchange_report(sim) == {"sinks": [], "sources": []}


def test_a_sink_covering_its_source_is_refused():
    sim = box()
    src = sim.add_source(TOP, rate=0.1, radius=R0)
    with pytest.raises(ValueError, match="covers"):
        sim.add_sink(sources.Box((0, 0, 0.1), (0.1, 0.1, 0.2)), recycle_to=src)
    with pytest.raises(ValueError, match="must be a Source"):
        sim.add_sink(BOTTOM, recycle_to="top")
    outside = sources.Box((0.2, 0.2, 0.2), (0.3, 0.3, 0.3))
    with pytest.raises(ValueError, match="outside the space"):
        sim.add_sink(outside)
    assert sources.exchange_report(sim)["sinks"] == []
