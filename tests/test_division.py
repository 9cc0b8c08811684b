"""Internal division: results do not depend on how the domain is divided.

A pair's force is computed once, by the region that owns its lower-index particle; the
forces on halo particles go back to their owners as a message. Only the order in which
force contributions are summed differs between divisions, so trajectories agree to
round-off over a short horizon and statistically over a long one.
"""

from __future__ import annotations

import numpy as np
import pytest

import hidem
from hidem.io import program as prog

SEED = 3


def flowing_box(regions, n=1500, seed=SEED, law="hertz", rolling=0.05):
    """Polydisperse frictional spheres falling in a box whose floor rises slowly."""
    sim = hidem.Simulation(law=law, gravity=(0, 0, -9.81), regions=regions)
    sim.add_material(hidem.Material(young=1e7, restitution=0.5, friction=0.5,
                                    rolling_friction=rolling, kn=2e3))
    sim.add_walls(hidem.box((0, 0, 0), (0.05, 0.05, 0.1)))
    sim.set_wall_motion(4, velocity=(0, 0, 0.005))       # the floor (z = 0) moves up
    pos, r = hidem.packing.random_box(n, ("uniform", 0.001, 0.0015), (0, 0, 0),
                                      (0.05, 0.05, 0.1), rng=seed)
    sim.add_particles(pos, r)
    return sim


@pytest.mark.parametrize("regions", [8, 27, 64])
def test_trajectory_equal_to_round_off(regions, dem):
    """0.04 s (over 20 rebuilds) of a flowing scene: every position within 1e-12 m
    of the undivided run. Round-off in the force sums is ~1e-16 relative; over this
    horizon its chaotic growth stays far below 1e-12 m (1e-9 of a radius)."""
    ref = flowing_box(1)
    ref.run(duration=0.04, progress=False)
    sim = flowing_box(regions)
    sim.run(duration=0.04, progress=False)
    assert sim.counts()["regions"] == regions
    assert sim.counts()["rebuilds"] > 20
    np.testing.assert_allclose(sim.positions, ref.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.velocities, ref.velocities, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim.angular_velocities, ref.angular_velocities, rtol=0,
                               atol=1e-6)
    # the same cards, with the same history
    pa, ha = dem.sorted_cards(ref)
    pb, hb = dem.sorted_cards(sim)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=1e-12)


def test_linear_law_and_two_regions_per_axis():
    ref = flowing_box(1, law="linear", rolling=0.0)
    ref.run(steps=800, progress=False)
    sim = flowing_box((2, 1, 3), law="linear", rolling=0.0)
    sim.run(steps=800, progress=False)
    np.testing.assert_allclose(sim.positions, ref.positions, rtol=0, atol=1e-12)


def _settle(regions, seed):
    sim = hidem.Simulation(law="hertz", gravity=(0, 0, -9.81), regions=regions)
    sim.add_material(hidem.Material(young=5e6, restitution=0.3, friction=0.5))
    sim.add_walls(hidem.box((0, 0, 0), (0.04, 0.04, 0.12)))
    pos, r = hidem.packing.random_box(2500, 0.0012, (0, 0, 0), (0.04, 0.04, 0.12),
                                      rng=seed)
    sim.add_particles(pos, r)
    ke = []
    sim.attach(lambda s: ke.append(s.energies()["kinetic"]), interval=0.01)
    sim.run(duration=0.6, progress=False)
    z = sim.positions[:, 2]
    rad = sim.radii
    # packing fraction of the bulk: spheres with centres between 2 and 6 radii... use a
    # slab well inside the bed, away from the floor and the free surface
    top = np.percentile(z + rad, 99)
    lo, hi = 0.2 * top, 0.7 * top
    inside = (z > lo) & (z < hi)
    phi = (4 / 3 * np.pi * rad[inside] ** 3).sum() / (0.04 * 0.04 * (hi - lo))
    return phi, np.array(ke)


@pytest.mark.slow
def test_long_horizon_statistics():
    """A bed poured and settled over 0.6 s (the trajectories have long diverged): the
    bulk packing fraction agrees within 0.02 (the spread between seeds of one division
    is of that order) and the kinetic-energy history has the same shape: the time of
    the peak within 0.02 s and the energy at every sample within 15 % of the peak."""
    phi1, ke1 = _settle(1, 7)
    for regions in (8, 64):
        phik, kek = _settle(regions, 7)
        assert abs(phik - phi1) < 0.02, (regions, phik, phi1)
        assert abs(int(np.argmax(kek)) - int(np.argmax(ke1))) <= 2
        assert np.max(np.abs(kek - ke1)) < 0.15 * ke1.max()


def test_regions_follow_the_particles():
    """A few particles flung far away must not empty the other regions: the largest
    region (owned + halo) stays near n / K instead of holding nearly everything, as a
    uniform grid over the bounding box would."""
    sim = hidem.Simulation(law="hertz", regions=8)
    sim.add_material(hidem.Material(young=1e7))
    pos, r = hidem.packing.lattice(4000, 0.001, spacing=0.00205)
    far = np.array([[100.0, 0, 0], [0, -80.0, 3.0], [0, 0, 250.0]])
    sim.add_particles(np.vstack([pos, far]), 0.001)
    sim.run(steps=2, progress=False)
    mem = sim.memory()
    # the division's share: member and halo lists (4 B each) and the rebuild scratch of
    # the largest region (36 B per particle)
    n = sim.n
    lists = 4 * n * 2
    largest = (mem["division"] - lists) / 36
    assert largest < 0.45 * n, largest


def test_memory_limit_refused_with_what_fits():
    sim = hidem.Simulation(law="hertz", memory_limit=2_000_000)
    sim.add_material(hidem.Material(young=1e7))
    pos, r = hidem.packing.lattice(20000, 0.001, spacing=0.002)
    sim.add_particles(pos, r)
    before = sim.snapshot()
    with pytest.raises(hidem.HidemError, match="fit"):
        sim.run(steps=1, progress=False)
    after = sim.snapshot()
    for k in ("position", "velocity", "angular_velocity"):
        np.testing.assert_array_equal(before[k], after[k])
    assert sim.step == 0


def test_regions_auto_picks_a_division_that_fits():
    """regions="auto" with memory_limit takes the fewest regions whose estimate fits, and
    refuses with the budget that would fit when none does. The estimate counts the
    division's boundary message (52 bytes per halo entry of every region, held through a
    run): on a packing of this size every division needs more than the undivided run
    (the message outweighs the 17-25 bytes per particle of transient cells it saves), so
    the undivided run is the one that fits under a budget between the two."""
    probe = hidem.Simulation(law="hertz")
    probe.add_material(hidem.Material(young=1e7))
    pos, r = hidem.packing.lattice(30000, 0.001, spacing=0.002)
    probe.add_particles(pos, r)
    est = {k: probe.memory_estimate(k) for k in (1, 8, 64)}
    e1, e64 = est[1]["total"], est[64]["total"]
    assert est[64]["transient"] < est[1]["transient"]         # smaller cells and buffers
    for k in (8, 64):
        assert est[k]["total"] > e1                           # but the message costs more
    sim = hidem.Simulation(law="hertz", regions="auto", memory_limit=(e1 + e64) // 2)
    sim.add_material(hidem.Material(young=1e7))
    sim.add_particles(pos, r)
    sim.run(steps=3, progress=False)
    assert np.prod(sim.regions) == 1
    # an explicit division that does not fit is refused, naming the one that would
    fixed = hidem.Simulation(law="hertz", regions=64, memory_limit=(e1 + e64) // 2)
    fixed.add_material(hidem.Material(young=1e7))
    fixed.add_particles(pos, r)
    with pytest.raises(hidem.HidemError, match=r"regions=1 needs .* and would fit"):
        fixed.run(steps=1, progress=False)
    assert fixed.step == 0
    # below every estimate: refused with the budget that would fit
    tight = hidem.Simulation(law="hertz", regions="auto", memory_limit=e1 - 1)
    tight.add_material(hidem.Material(young=1e7))
    tight.add_particles(pos, r)
    with pytest.raises(hidem.HidemError, match="a budget of at least"):
        tight.run(steps=1, progress=False)
    assert tight.step == 0


def test_program_with_division_matches_python(tmp_path):
    """The standalone program with regions = (2, 2, 2) in its namelist gives the state
    of the Python layer run undivided and divided, to round-off (1e-12 m)."""
    base = flowing_box((2, 2, 2), n=600)
    d = prog.write_program_input(base, tmp_path, steps=600)
    assert list(prog.read_program_input(d)["run"]["regions"]) == [2, 2, 2]
    res = prog.run_program(d)
    snap = prog.read_snapshot(res.final)
    py = flowing_box((2, 2, 2), n=600)
    py.run(steps=600, progress=False)
    ref = flowing_box(1, n=600)
    ref.run(steps=600, progress=False)
    order = np.argsort(snap["id"])
    np.testing.assert_allclose(snap["position"][order], py.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(snap["position"][order], ref.positions, rtol=0, atol=1e-12)


def test_threads_give_the_same_result_bit_for_bit():
    """Regions computed on two threads at once: the boundary message is delivered and
    every sum taken in region order, so the state is the same bit for bit as on one
    thread (in a build without OpenMP the second thread simply does not exist)."""
    a = flowing_box(8, n=600)
    a.run(steps=300, progress=False)
    b = flowing_box(8, n=600)
    b.threads = 2
    b.run(steps=300, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    np.testing.assert_array_equal(a.angular_velocities, b.angular_velocities)
    assert a.energies() == b.energies()
    with pytest.raises(ValueError, match="threads"):
        b.threads = 0


def test_integrator_threads_give_the_same_result_bit_for_bit():
    """The integrator's loop runs on the threads too, in blocks of 8192 particles whose
    energy sums are added in block order (hidem_integrator_loops.f90): 20000 falling
    spheres with rotation (three blocks), undivided, on two threads end in the same
    state and energy ledger, bit for bit, as on one."""
    def gas():
        sim = hidem.Simulation(law="hertz", gravity=(0, 0, -9.81))
        sim.add_material(hidem.Material(young=1e7, restitution=0.5, friction=0.5))
        sim.add_walls(hidem.box((0, 0, 0), (0.2, 0.2, 0.1)))
        pos, r = hidem.packing.random_box(20000, ("uniform", 0.001, 0.0015), (0, 0, 0),
                                          (0.2, 0.2, 0.1), rng=SEED)
        rng = np.random.default_rng(SEED)
        sim.add_particles(pos, r, velocities=rng.normal(0.0, 0.2, (20000, 3)),
                          angular_velocities=rng.normal(0.0, 20.0, (20000, 3)))
        return sim
    a = gas()
    a.run(steps=200, progress=False)
    b = gas()
    b.threads = 2
    b.run(steps=200, progress=False)
    assert a.counts()["pair_contacts"] + a.counts()["wall_contacts"] > 0
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    np.testing.assert_array_equal(a.angular_velocities, b.angular_velocities)
    assert a.energies() == b.energies()


def test_extents_come_from_the_core_and_match_the_positions():
    # the region shape of an int count is chosen from the bounding box, which the core
    # computes (no (n, 3) copy); it must equal the extents of the positions exactly
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.3, 0.7, (400, 3)) * [1.0, 2.0, 0.5]
    sim = hidem.Simulation(law="hertz", dt=1e-6)
    sim.add_material(hidem.Material(young=1e7))
    assert sim._extents() is None
    sim.add_particles(pos * 10, np.full(400, 1e-3))   # spacing ~1 m: no overlaps
    np.testing.assert_array_equal(sim._extents(), np.ptp(sim.positions, axis=0))


def test_halo_slots_are_made_with_the_particles():
    """With a division set before the particles, the particle arrays are allocated once
    with room for the halo slots (planned from the positions given), so the first
    divided step does not grow them: growing would hold an old and a new copy of each
    (3, n) array at once, 24 bytes per particle, the largest transient of a run. The
    slots are few: the largest region's halo and a quarter more."""
    sim = flowing_box(27)
    n = sim.n
    before = sim.memory()["particles"]
    per_particle = 18 * 8 + 3 * 8 + 13       # bytes of one slot (hidem_particles)
    slots = before // per_particle
    assert n < slots < 2 * n, (n, slots)
    sim.run(steps=50, progress=False)
    assert sim.counts()["rebuilds"] >= 1
    assert sim.memory()["particles"] == before
    # undivided: no spare slots at all
    one = flowing_box(1)
    assert one.memory()["particles"] == n * per_particle
