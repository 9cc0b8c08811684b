"""Bad input to sources and sinks (issue 20's list): a region outside every wall or of
no size, a band wider or deeper than the shell, non-finite velocities, a rate or count
that cannot fit (the message says how much fits), a radius larger than the region, a
sink covering its own source: a ValueError at the call, nothing added, and the scene
runs on as before.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import hidem
from hidem import sources

SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=20.0)
LO, HI = np.zeros(3), np.array([0.1, 0.1, 0.2])
TOP = sources.Box((0.005, 0.005, 0.15), (0.095, 0.095, 0.195))
R0 = 1.0e-3


def box():
    sim = hidem.Simulation(law="linear", dt="auto", skin=5e-4, gravity=(0, 0, -9.81))
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    pos, r = hidem.packing.random_box(30, 1.5e-3, LO, HI * [1, 1, 0.1], rng=0)
    sim.add_particles(pos, r)
    return sim


def shell():
    """A core of radius 0.08 m (a sphere wall) with a shell 0.08-0.1 m about it."""
    sim = hidem.Simulation(law="hertz", dt="auto")
    sim.add_material(hidem.GLASS)
    sim.set_central_gravity((0, 0, 0), 9.81 * 0.08 ** 2)
    sim.add_wall(hidem.Sphere((0, 0, 0), 0.08, inside=False))
    pos, r = hidem.packing.random_shell(40, 2e-3, (0, 0, 0), 0.08, 0.1, rng=0)
    sim.add_particles(pos, r)
    return sim


def unchanged(sim, n0):
    assert sources.exchange_report(sim) == {"sinks": [], "sources": []}
    assert sim._sources == [] and sim._sinks == [] and sim.n == n0
    sim.run(steps=3, progress=False)
    assert sim.n == n0


OUTSIDE = sources.Box((0.2, 0.2, 0.2), (0.3, 0.3, 0.3))


@pytest.mark.parametrize("make,call,words", [
    # outside every wall: no particle can ever be there
    (box, lambda s: s.add_source(OUTSIDE, rate=0.1, radius=R0), "outside the space"),
    (box, lambda s: s.add_sink(OUTSIDE), "outside the space"),
    (shell, lambda s: s.add_source(sources.Band((0, 0, 0), (0, 0, 1), 0.01, 0.07, 0.02),
                                   rate=0.1, radius=1e-3), "outside the space"),
    # of no size (thinner than any sample of its bounding box)
    (box, lambda s: s.add_source(sources.Box((0, 0, 0.1), (0.1, 0.1, 0.1)),
                                 rate=0.1, radius=R0), "zero or negative size"),
    (box, lambda s: s.add_sink(sources.Band((0.05, 0.05, 0.1), (0, 0, 1), 1e-9, 0.04,
                                            0.01)), "zero size"),
    (box, lambda s: s.add_source(sources.Band((0.05, 0.05, 0.1), (0, 0, 1), 1e-9, 0.04,
                                              0.01), rate=0.1, radius=R0), "zero size"),
    # non-finite values
    (box, lambda s: s.add_source(TOP, rate=0.1, radius=R0, velocity=(math.inf, 0, 0)),
     "not finite"),
    (box, lambda s: s.add_source(TOP, rate=math.nan, radius=R0), "rate"),
    (box, lambda s: s.add_source(TOP, rate=0.1, radius=math.nan), "radius"),
    # what cannot fit: the message says how much does
    (box, lambda s: s.add_source(TOP, rate=10.0, radius=R0, stop=1.0),
     r"holds at most about \d"),
    (box, lambda s: s.add_source(TOP, count=10 ** 7, radius=R0, stop=1.0),
     r"holds at most about \d+ of them"),
    # a radius larger than the region
    (box, lambda s: s.add_source(sources.Box((0, 0, 0.1), (0.1, 0.1, 0.101)), rate=0.1,
                                 radius=R0), "larger than the box region"),
])
def test_refused_at_the_call_with_nothing_changed(make, call, words):
    sim = make()
    n0 = sim.n
    with pytest.raises(ValueError, match=words):
        call(sim)
    unchanged(sim, n0)


@pytest.mark.parametrize("args,words", [
    ((0.25, 0.1, 0.01), "wider than the shell"),   # width > 2 outer radius
    ((0.01, 0.1, 0.15), "deeper"),                 # depth > outer radius
])
def test_a_band_wider_or_deeper_than_the_shell(args, words):
    with pytest.raises(ValueError, match=words):
        sources.Band((0, 0, 0), (0, 0, 1), *args)


def test_a_sink_covering_its_own_source_either_way():
    sim = box()
    n0 = sim.n
    src = sim.add_source(TOP, rate=0.1, radius=R0)
    with pytest.raises(ValueError, match="covers 100 % of source 0"):
        sim.add_sink(sources.Box((0, 0, 0.1), (0.1, 0.1, 0.2)), recycle_to=src)
    # a sink first, then a source inside it
    sim2 = box()
    sim2.add_sink(sources.Box((0, 0, 0.1), (0.1, 0.1, 0.2)))
    with pytest.raises(ValueError, match="sink 0 covers 100 %"):
        sim2.add_source(TOP, rate=0.1, radius=R0)
    assert len(sources.exchange_report(sim2)["sources"]) == 0
    assert len(sources.exchange_report(sim)["sinks"]) == 0 and sim.n == n0


def test_a_run_of_no_particles_keeps_the_clock():
    """A scene without particles (a source that has not started yet, say) has no time
    step: run(duration=...) is refused, the clock untouched (it used to advance by
    hundreds of seconds of a made-up step)."""
    sim = hidem.Simulation(law="linear", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    with pytest.raises(ValueError, match="no particles"):
        sim.run(duration=0.01, progress=False)
    assert sim.time == 0.0 and sim.step == 0


def test_a_thin_band_on_a_large_shell_is_not_taken_for_zero_size():
    """The ridge of examples/shell.py --long (a band 0.12 m wide and 0.15 m deep along a
    1.2 rad arc of a 3.56 m sphere) fills ~2e-4 of its bounding box: the sample draws on
    until it holds points, and the volume estimate is the band's (analytic, for a depth
    small against the radius: width x depth x arc length at mid-depth; 30 %: the
    estimate rests on ~20 points, a relative spread of ~1 / sqrt(20) = 22 %)."""
    r_out, width, depth, half_arc = 3.564, 0.12, 0.15, 0.6
    band = sources.Band((0, 0, 0), (1, 0, 0), width, r_out, depth, along=(0, 0, 1),
                        half_arc=half_arc)
    pts = band.sample(8192)
    assert len(pts) >= 16 and band.contains(pts).all()
    exact = width * depth * 2 * half_arc * (r_out - depth / 2)
    assert abs(band.volume() - exact) < 0.3 * exact
    sim = hidem.Simulation(law="hertz", dt="auto")
    sim.add_material(hidem.GLASS)
    sim.add_wall(hidem.Sphere((0, 0, 0), r_out - depth, inside=False))
    sim.add_driven_region(band, velocity=sources.Radial(0.05))
    assert len(sources.driven_regions(sim)) == 1
