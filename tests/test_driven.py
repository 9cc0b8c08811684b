"""Driven regions (issue 20): particles whose centre lies in a region move with the
velocity it imposes (reproduced to round-off), enter and leave it, the work the regions
do closes the energy ledger, a run does not depend on its chunking, a checkpoint carries
the regions (restart bit for bit), the standalone program runs them bit-identically, and
bad input is refused with nothing changed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc
from hidem import sources
from hidem.io.program import read_snapshot, run_program, write_program_input

LO, HI = np.zeros(3), np.array([0.03, 0.03, 0.06])
R = 1.5e-3
#: the lifting region: the bottom layer of the box, driven up at UP m/s
LIFT = sources.Box((0.0, 0.0, 0.0), (0.03, 0.03, 0.008))
UP = np.array([0.0, 0.0, 0.5])
#: a layer in the middle of the box driven down: beads fall into it and leave below
MID = sources.Box((0.0, 0.0, 0.012), (0.03, 0.03, 0.024))
DOWN = np.array([0.0, 0.0, -0.3])
#: a soft linear material for beads of 0.1 mm at dt = 1e-5 s (critical step ~ 3e-4 s)
SOFT = hidem.Material(young=1e6, poisson=0.25, density=2500.0, restitution=0.5,
                      friction=0.5, kn=0.1)


def pile(n=300, seed=1, regions=(1, 1, 1), threads=1, law="hertz"):
    """A loose pile of glass beads in a box under gravity (no region yet)."""
    sim = hidem.Simulation(law=law, dt="auto", gravity=(0, 0, -9.81), regions=regions,
                           threads=threads)
    sim.add_material(hidem.GLASS)
    sim.add_walls(hidem.box(LO, HI))
    pos, r = hidem.packing.random_box(n, R, LO, HI * [1, 1, 0.6], rng=seed)
    sim.add_particles(pos, r)
    return sim


def flow(e: dict, pe0: float) -> float:
    """The energy that flowed [J]: the regions' work, what was dissipated, the change of
    potential energy (the kinetic energy is bounded by their sum)."""
    return abs(e["driven_work"]) + e["damping"] + abs(e["friction"]) \
        + abs(e["potential"] - pe0) + abs(e["boundary_work"])


def test_imposed_velocity_is_exact_and_particles_enter_and_leave():
    sim = pile()
    sim.add_driven_region(MID, velocity=DOWN)
    sim.run(steps=1, progress=False)
    prev = sim.driven
    entered, left = 0, 0
    for _ in range(20):
        sim.run(duration=1e-3, progress=False)
        d = sim.driven
        inside = MID.contains(sim.positions)
        # exactly the particles whose centre is in the region at the last whole step
        assert d.any()
        assert np.array_equal(d, inside), np.flatnonzero(d != inside)
        # their velocity is the field's, bit for bit; their spin zero
        assert np.array_equal(sim.velocities[d], np.broadcast_to(DOWN, (d.sum(), 3)))
        assert not sim.angular_velocities[d].any()
        entered += int((d & ~prev).sum())
        left += int((prev & ~d).sum())
        prev = d
    # beads fall into the layer from above and are driven out through its bottom
    assert entered > 5 and left > 5, (entered, left)


def test_displacement_of_a_driven_particle_is_dt_times_the_field():
    """A bead that stays driven for k steps moves by k dt v to round-off (each step adds
    dt v to its position: the error is a few ulps of the position per step)."""
    sim = pile(n=200)
    big = sources.Box((0.0, 0.0, 0.0), (0.03, 0.03, 0.06))   # the whole box
    v = np.array([0.0, 0.0, 1e-3])
    sim.add_driven_region(big, velocity=v)
    sim.run(steps=1, progress=False)
    x0 = sim.positions
    k = 500
    sim.run(steps=k, progress=False)
    assert sim.driven.all()
    dx = sim.positions - x0
    err = np.abs(dx - k * sim.dt * v).max()
    # k additions of dt v (about 1e-8 m) to coordinates of 1e-2 m: each rounds by at
    # most half an ulp of 0.06 m (3.5e-18 m)
    assert err <= k * np.spacing(0.06), err


def test_energy_ledger_closes_with_the_regions_work():
    sim = pile(n=300)
    sim.add_driven_region(LIFT, velocity=UP)
    sim.run(steps=1, progress=False)
    pe0 = sim.energies()["potential"]
    sim.run(duration=0.02, progress=False)     # every bead lifted out of the region
    e = sim.energies()
    f = flow(e, pe0)
    assert e["driven_work"] > 0       # the lift does work against gravity
    # the closure of a stable velocity-Verlet run with transitions in and out of the
    # region: far below 1e-3 of the energy that flowed (the issue's bound)
    assert abs(e["closure_error"]) < 1e-3 * f, (e, f)


def test_a_run_does_not_depend_on_its_chunking():
    a = pile(n=200)
    b = pile(n=200)
    for s in (a, b):
        s.add_driven_region(LIFT, velocity=UP)
    a.run(steps=600, chunk=600, progress=False)
    b.run(steps=600, chunk=37, progress=False)
    for key in ("positions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.energies() == b.energies()


def test_a_callable_field_is_evaluated_before_every_chunk():
    sim = pile(n=200)
    seen = []

    def field(t):
        seen.append(t)
        return (0.0, 0.0, 0.05) if t < 2e-3 else (0.0, 0.0, -0.01)
    sim.add_driven_region(LIFT, velocity=field)
    sim.run(duration=4e-3, chunk=50, progress=False)
    assert len(seen) >= 3 and seen[-1] >= 2e-3
    d = sim.driven
    assert d.any()
    assert np.array_equal(sim.velocities[d], np.broadcast_to([0.0, 0.0, -0.01],
                                                             (d.sum(), 3)))


def test_radial_field_on_a_cap_of_free_particles():
    """Free particles (no gravity, no contacts) in a cap driven radially outwards move
    along their radius at the speed; once out of the cap they keep that velocity, and
    their kinetic energy is exactly the work booked for the region."""
    sim = hidem.Simulation(law="linear", dt=1e-5, skin=1e-3)
    sim.add_material(SOFT)
    m = 40
    k = np.arange(m)
    th = 0.5 * np.sqrt((k + 0.5) / m)          # a spiral about the pole, ~1 cm apart
    ph = k * math.pi * (3 - math.sqrt(5))
    u = np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]
    pos = u * (0.085 + 0.2e-3 * k)[:, None]
    sim.add_particles(pos, 1e-4)
    cap = sources.Cap((0, 0, 0), (0, 0, 1), 0.6, 0.1, 0.02)
    assert cap.contains(sim.positions).all()
    sim.add_driven_region(cap, velocity=sources.Radial(2.0))
    sim.run(steps=1, progress=False)
    x = sim.positions
    d = sim.driven
    assert d.all()
    rhat = x / np.linalg.norm(x, axis=1)[:, None]
    # the field at each bead: 2 m/s along its radius, to round-off of the unit vector
    assert np.abs(sim.velocities - 2.0 * rhat).max() < 1e-15
    sim.run(steps=1500, progress=False)       # 15 ms at 2 m/s: 3 cm, out of the cap
    assert not sim.driven.any()
    e = sim.energies()
    ke = e["kinetic"]
    # the region's work is the kinetic energy it gave the beads on their way out
    # (no contacts: every joule is in the transitions), to round-off of the sums
    assert ke > 0 and abs(e["driven_work"] - ke) <= 1e-12 * ke
    assert abs(e["closure_error"]) <= 1e-12 * ke


def test_band_region_geometry():
    """A band about the equator (normal z) of half-width 1 cm in a shell 0.09-0.1 m, and
    an arc of it: the core's membership equals the NumPy formula of the region."""
    band = sources.Band((0, 0, 0), (0, 0, 1), 0.02, 0.1, 0.01)
    arc = sources.Band((0, 0, 0), (0, 0, 1), 0.02, 0.1, 0.01, along=(1, 0, 0),
                       half_arc=0.5)
    p = np.array([[0.095, 0, 0], [0.095, 0, 0.011], [0.08, 0, 0], [0, 0.095, 0.005],
                  [-0.095, 0, 0]])
    assert band.contains(p).tolist() == [True, False, False, True, True]
    assert arc.contains(p).tolist() == [True, False, False, False, False]
    sim = hidem.Simulation(law="linear", dt=1e-5, skin=1e-3)
    sim.add_material(SOFT)
    rng = np.random.default_rng(0)
    q = rng.uniform([-0.1, -0.1, -0.015], [0.1, 0.1, 0.015], (3000, 3))
    q = q[np.linalg.norm(q, axis=1) > 0.085]
    # beads of 0.1 mm on random sites some mm apart (this seed: none touch)

    sim.add_particles(q, 1e-4)
    sim.add_driven_region(arc, velocity=(0.0, 0.0, 0.0))
    sim.run(steps=1, progress=False)
    assert np.array_equal(sim.driven, arc.contains(sim.positions))
    assert 20 < sim.driven.sum() < len(q) - 20


def test_checkpoint_restart_is_bit_identical(tmp_path):
    a = pile(n=250)
    a.add_driven_region(LIFT, velocity=UP)
    a.run(steps=700, progress=False)
    path = hc.write(a, tmp_path / "c.bin")
    assert hc.read(path)["sources"] is not None
    a.run(steps=700, progress=False)
    b = hc.restart(path)
    assert len(b._driven) == 1 and np.array_equal(b._driven[0].field_now()["velocity"], UP)
    b.run(steps=700, progress=False)
    for key in ("positions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.energies() == b.energies()
    # and through HDF5 and back
    h5 = hc.to_hdf5(path, tmp_path / "c.h5")
    back = hc.from_hdf5(h5, tmp_path / "c2.bin")
    assert back.read_bytes() == path.read_bytes()


def test_program_runs_the_regions_bit_identically(tmp_path):
    sim = pile(n=200, law="linear")
    sim.add_driven_region(LIFT, velocity=UP)
    sim.add_driven_region(sources.Cylinder((0.015, 0.015, 0.03), (0, 0, 1), 0.004, 0.004),
                          velocity=sources.Radial(-0.02), edge=1e-3)
    nml = write_program_input(sim, tmp_path, steps=800)
    assert "&driven" in nml.read_text()
    sim.run(steps=800, progress=False)
    res = run_program(nml, timeout=120)
    snap = read_snapshot(res.final)
    s = sim.snapshot()
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(s[k], snap[k]), k
    e = sim.energies()
    for k in e:
        if k in snap["energies"]:
            assert e[k] == snap["energies"][k], k


def test_divided_and_threaded_runs_agree():
    """Internal division with 1 or 2 threads: the same bits (sums in region order), and
    the field imposed exactly either way."""
    a = pile(n=300, regions=(2, 2, 1), threads=1)
    b = pile(n=300, regions=(2, 2, 1), threads=2)
    for s in (a, b):
        s.add_driven_region(LIFT, velocity=UP)
        s.run(steps=600, progress=False)
    assert np.array_equal(a.positions, b.positions)
    d = a.driven
    assert d.any() and np.array_equal(a.velocities[d], np.broadcast_to(UP, (d.sum(), 3)))


def test_scalar_kernel_gives_the_same_membership():
    a = pile(n=200)
    a.kernel = "scalar"
    a.add_driven_region(LIFT, velocity=UP)
    a.run(steps=400, progress=False)
    d = a.driven
    assert np.array_equal(d, LIFT.contains(a.positions))
    assert np.array_equal(a.velocities[d], np.broadcast_to(UP, (d.sum(), 3)))


# ---- bad input: a clear error at the call, nothing changed -------------------------

@pytest.mark.parametrize("make,words", [
    (lambda: sources.Box((0, 0, 0), (0.01, 0.0, 0.01)), "zero or negative size"),
    (lambda: sources.Cylinder((0, 0, 0), (0, 0, 0), 0.01, 0.01), "nonzero vector"),
    (lambda: sources.Cylinder((0, 0, 0), (0, 0, 1), 0.0, 0.01), "radius"),
    (lambda: sources.Band((0, 0, 0), (0, 0, 1), 0.3, 0.1, 0.01), "wider than the shell"),
    (lambda: sources.Band((0, 0, 0), (0, 0, 1), 0.01, 0.1, 0.2), "deeper"),
    (lambda: sources.Cap((0, 0, 0), (0, 0, 1), 4.0, 0.1, 0.01), "half_angle"),
    (lambda: sources.Box((0, 0, 0), (float("nan"), 1, 1)), "not finite"),
    (lambda: sources.Band((0, 0, 0), (0, 0, 1), 0.01, 0.1, 0.01, along=(0, 0, 2),
                          half_arc=1.0), "parallel"),
])
def test_bad_regions_are_refused(make, words):
    with pytest.raises(ValueError, match=words):
        make()


@pytest.mark.parametrize("kw,words", [
    (dict(velocity=(0, float("nan"), 0)), "not finite"),
    (dict(velocity=(0, 1)), "3-vector"),
    (dict(velocity=sources.Radial(float("inf"), (0, 0, 0))), "finite"),
    (dict(velocity=lambda t: (0, 0, float("nan"))), "not finite"),
    (dict(velocity=(0, 0, 1), edge=-1.0), "edge"),
    (dict(velocity=(0, 0, 1), edge=0.5), "deeper than"),
    (dict(velocity=sources.Radial(1.0)), "Radial"),
])
def test_bad_fields_are_refused_with_nothing_changed(kw, words):
    sim = pile(n=50)
    with pytest.raises(ValueError, match=words):
        sim.add_driven_region(LIFT, **kw)
    assert sources.driven_regions(sim) == [] and sim._driven == []
    sim.run(steps=5, progress=False)
    assert not sim.driven.any()


def test_a_region_behind_the_walls_is_refused():
    sim = hidem.Simulation(law="hertz", dt="auto")
    sim.add_material(hidem.GLASS)
    sim.add_wall(hidem.Sphere((0, 0, 0), 0.08, inside=False))     # the rigid core
    inner = sources.Band((0, 0, 0), (0, 0, 1), 0.02, 0.07, 0.02)  # inside the core
    with pytest.raises(ValueError, match="outside the space the walls leave"):
        sim.add_driven_region(inner, velocity=sources.Radial(1.0))
    outside_box = sources.Box((0.1, 0.1, 0.1), (0.2, 0.2, 0.2))
    sim2 = pile(n=20)
    with pytest.raises(ValueError, match="outside the space the walls leave"):
        sim2.add_driven_region(outside_box, velocity=(0, 0, 1))
    assert sources.driven_regions(sim) == [] and sources.driven_regions(sim2) == []


def test_a_scene_without_regions_books_nothing(tmp_path):
    sim = pile(n=100)
    sim.run(steps=200, progress=False)
    assert sim.energies()["driven_work"] == 0.0
    assert not sim.driven.any()
    assert hc.read(hc.write(sim, tmp_path / "c.bin"))["sources"] is None
