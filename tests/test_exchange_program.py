"""Sources and sinks in the standalone program (issue 20): the ``&source`` and ``&sink``
groups that hidem.io.program.write_program_input writes, read by hidem-run, which then
feeds and drains the scene on its own, bit for bit as the Python layer does; bad values
refused by both in the same words, before anything runs.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

import hidem
from hidem import sources
from hidem.io import program
from hidem.io.namelist import NamelistError
from hidem.io.program import read_snapshot, run_program, write_program_input

#: the soft linear material of tests/test_exchange.py: dt ~ 1e-4 s for 1-1.5 mm beads
SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=20.0)
LO, HI = np.zeros(3), np.array([0.1, 0.1, 0.2])
TOP = sources.Box((0.005, 0.005, 0.15), (0.095, 0.095, 0.195))
SIDE = sources.Cylinder((0.05, 0.05, 0.1), (0, 0, 1), 0.03, 0.02)
BOTTOM = sources.Box((0.0, 0.0, 0.0), (0.1, 0.1, 0.02))
R0, R1 = 1.0e-3, 1.5e-3


def fed_and_drained():
    """A box whose bottom sink recycles into a source at the top (discrete sizes by
    mass), plus a source counting lognormal spheres in a cylinder; 60 beads to start
    with, all of them in the sink (so it removes and recycles from the first step)."""
    sim = hidem.Simulation(law="linear", dt="auto", skin=5e-4, gravity=(0, 0, -9.81))
    sim.add_material(SOFT)
    sim.add_walls(hidem.box(LO, HI))
    pos, r = hidem.packing.random_box(60, R1, LO, HI * [1, 1, 0.1], rng=0)
    sim.add_particles(pos, r)
    top = sim.add_source(TOP, rate=0.05, radius=("discrete", [R0, 1.25e-3, R1],
                                                  [0.2, 0.3, 0.5]),
                         velocity=(0, 0, -0.5), seed=11)
    sim.add_source(SIDE, count=150, radius=("lognormal", 1.2e-3, 0.15, R0, R1),
                   velocity=(0.1, 0, 0), seed=4, stop=0.08, tries=50)
    sim.add_sink(BOTTOM, recycle_to=top)
    return sim


def test_the_program_feeds_and_drains_bit_identically(tmp_path):
    sim = fed_and_drained()
    steps = 1000
    nml = write_program_input(sim, tmp_path, steps=steps)
    text = nml.read_text()
    assert text.count("&source") == 2 and text.count("&sink") == 1
    back = program.read_program_input(nml)
    assert [s["distribution"].strip() for s in back["sources"]] == ["discrete", "lognormal"]
    assert back["sinks"][0]["recycle_to"] == 0
    sim.run(steps=steps, progress=False)
    rep = sources.exchange_report(sim)
    # the scene did what it is for: the sink removed and recycled, both sources inserted
    assert rep["sinks"][0]["removed"] >= 60
    assert rep["sources"][0]["recycled_mass"] > 0 and rep["sources"][0]["inserted"] > 20
    # the count source on schedule: 150 over 0.08 s, attempts every 20 steps
    assert abs(rep["sources"][1]["inserted"] - 150 * sim.time / 0.08) \
        <= 150 * 20 * sim.dt / 0.08 + 1
    res = run_program(nml, timeout=300)
    snap = read_snapshot(res.final)
    s = sim.snapshot()
    assert snap["step"] == sim.step
    assert len(snap["id"]) == sim.n
    for k in ("position", "velocity", "angular_velocity", "radius", "id"):
        assert np.array_equal(s[k], snap[k]), k
    e = sim.energies()
    for k in e:
        if k in snap["energies"]:
            assert e[k] == snap["energies"][k], k


def test_a_source_that_acted_goes_through_a_checkpoint(tmp_path):
    sim = fed_and_drained()
    sim.run(steps=50, progress=False)
    with pytest.raises(ValueError, match="through a checkpoint"):
        write_program_input(sim, tmp_path, steps=10)


def _input(tmp_path):
    sim = fed_and_drained()
    nml = write_program_input(sim, tmp_path, steps=5)
    sim.close()
    return nml


def _refused(tmp_path, old, new, words):
    """Replace ``old`` by ``new`` in the input: the program (exit 1, nothing written)
    and the Python reader refuse it with ``words``."""
    nml = _input(tmp_path)
    text = nml.read_text()
    assert old in text, old
    nml.write_text(text.replace(old, new, 1))
    r = subprocess.run([str(program.program_path()), nml.name], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and words in r.stderr, r.stderr
    assert not any(p.name.startswith("snap") for p in tmp_path.iterdir())
    with pytest.raises(NamelistError, match=words.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        program.read_program_input(nml)


@pytest.mark.parametrize("old,new,words", [
    ("count = 150", "count = 150, rate = 0.1",
     "&source: give exactly one of rate > 0 [kg/s] and count > 0 [particles]"),
    ("rate = 0.05", "rate = 0.0",
     "&source: give exactly one of rate > 0 [kg/s] and count > 0 [particles]"),
    ("distribution = 'lognormal'", "distribution = 'gaussian'",
     "&source: distribution = 'gaussian' must be one of 'uniform', 'volume', 'lognormal', "
     "'discrete'"),
    ("recycle_to = 0", "recycle_to = -3", "&sink: recycle_to = -3 must be >= -1"),
    ("seed = 4", "seed = -4", "&source: seed = -4 must be >= 0"),
    ("tries = 50", "tries = 0", "&source: tries = 0 must be >= 1"),
])
def test_bad_source_and_sink_values_are_refused_by_both(tmp_path, old, new, words):
    _refused(tmp_path, old, new, words)


def test_the_core_refuses_what_the_rules_let_through(tmp_path):
    """A sink naming a source that does not exist, a count without a finite stop: the
    core's check, at the group, before a step."""
    for old, new, words in [("recycle_to = 0", "recycle_to = 5", "names no source"),
                            ("stop = 0.08", "stop = 0.08, start = 0.09", "stop > start")]:
        nml = _input(tmp_path)
        nml.write_text(nml.read_text().replace(old, new, 1))
        r = subprocess.run([str(program.program_path()), nml.name], cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and words in r.stderr, r.stderr
        assert not any(p.name.startswith("snap") for p in tmp_path.iterdir())


def test_hand_written_groups_run_with_their_defaults(tmp_path):
    """A hand-written input: a discrete source without rmin/rmax (taken from its radii),
    a lognormal one without a truncation (median exp(-/+ 3 sigma)), a sink recycling
    into the first; the program runs it and inserts sizes of those laws only."""
    sim = fed_and_drained()
    nml = write_program_input(sim, tmp_path, steps=400)
    ids0 = sim.ids.copy()
    sim.close()
    text = nml.read_text()
    head = text[:text.index("! source 0")]
    groups = """&source
  shape = 'box', lo = 0.005, 0.005, 0.15, hi = 0.095, 0.095, 0.195, rate = 0.05,
  velocity = 0.0, 0.0, -0.5, seed = 11, distribution = 'discrete',
  radii = 0.001, 0.0015, fractions = 0.5, 0.5
/
&source
  shape = 'cylinder', origin = 0.05, 0.05, 0.1, axis = 0.0, 0.0, 1.0, radius = 0.03,
  half_length = 0.02, count = 100, stop = 0.05, distribution = 'lognormal',
  median = 0.0012, sigma = 0.05
/
&sink
  shape = 'box', lo = 0.0, 0.0, 0.0, hi = 0.1, 0.1, 0.02, recycle_to = 0
/
"""
    nml.write_text(head + groups)
    back = program.read_program_input(nml)
    assert len(back["sources"]) == 2 and len(back["sinks"]) == 1
    res = run_program(nml, timeout=300)
    snap = read_snapshot(res.final)
    new = ~np.isin(snap["id"], ids0)
    r = snap["radius"][new]
    assert len(r) > 20
    lo, hi = 0.0012 * np.exp(-3 * 0.05), 0.0012 * np.exp(3 * 0.05)
    assert np.all(np.isin(r, [0.001, 0.0015]) | ((r >= lo) & (r <= hi)))
    assert np.isin(r, [0.001, 0.0015]).any() and (~np.isin(r, [0.001, 0.0015])).any()
