"""The batched contact kernel (fortran/hidem_contact_batch.f90) against the scalar one
(fortran/hidem_contact.f90): the same physics, so the same run up to round-off.

The batched kernel evaluates 64 touching pairs at a time in the vector unit, with its
square roots arranged differently and every branch of the scalar law (sliding or not,
friction or not, a prescribed partner, a zero tangential stiffness) turned into a
select. A mistake in any of those shows here as a trajectory, a spring or an energy
account that leaves the scalar run's by far more than round-off. Measured over the 400
steps of test_batched_kernel_equals_scalar: positions 5e-18 m (Hertz) and 3e-17 m
(linear) apart, velocities 1e-13 and 3e-13 m/s, spins 4e-11 and 8e-11 rad/s, energy
accounts 1e-14 relative; the tolerances are about 1000 times those, while a wrong select
(the dashpot kept while sliding, the spring of a frictionless pair stretched, m* of a
prescribed partner) changes the forces of the contacts concerned by tens of percent.
"""

from __future__ import annotations

import numpy as np
import pytest

import hidem


def scene(kernel, law="hertz", seed=3, n=600, rolling=0.0, kt_ratio=2.0 / 7.0):
    """A shaken, compressed block of spheres in a box under gravity: an hcp lattice of
    touching spheres whose radii are then grown by 0 to 1 % (overlaps up to 2 % of r,
    about 8 contacts per sphere), two materials (the second frictionless, so about half
    of the pairs have mu = 0 by the geometric mean), a few spheres whose motion is
    prescribed, random velocities and spins (many sliding contacts)."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law=law, gravity=(0, 0, -9.81))
    sim.kernel = kernel
    sim.set_guard(initial_overlap=0.05)
    sim.add_material(hidem.Material(young=1e7, restitution=0.5, friction=0.5,
                                    rolling_friction=rolling, kn=2e3, kt_ratio=kt_ratio))
    sim.add_material(hidem.Material(young=3e7, poisson=0.3, density=1500,
                                    restitution=0.8, friction=0.0, kn=4e3,
                                    kt_ratio=kt_ratio))
    r0 = 1.0e-3
    pos, r = hidem.packing.lattice(n, r0, spacing=2 * r0, kind="hcp")
    r = r * (1.0 + 0.01 * rng.random(n))
    sim.add_walls(hidem.box((0, 0, 0), pos.max(axis=0) + r0))
    mat = (rng.random(n) < 0.3).astype(int)
    fixed = np.zeros(n, bool)
    fixed[rng.choice(n, 12, replace=False)] = True
    vel = rng.normal(0, 0.05, (n, 3))
    vel[fixed] = (0.0, 0.0, 0.01)
    sim.add_particles(pos, r, material=mat, velocities=vel, fixed=fixed,
                      angular_velocities=rng.normal(0, 20.0, (n, 3)))
    return sim


def sliding_share(sim):
    """Share of the touching pairs that slide, |ft| = mu fn (to 1e-9), and of those that
    stick with friction: both kinds must be in the scene for the test to mean anything."""
    c = sim.contacts()
    pairs = c["j"] >= 0
    i, j, f = c["i"][pairs], c["j"][pairs], c["force"][pairs]
    x = sim.positions
    nrm = x[i] - x[j]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    fn = np.einsum("ij,ij->i", f, nrm)
    ft = np.linalg.norm(f - fn[:, None] * nrm, axis=1)
    mats = sim.material_indices
    fric = (mats[i] == 0) & (mats[j] == 0) & (fn > 0)
    slide = fric & (np.abs(ft - 0.5 * fn) <= 1e-9 * np.abs(fn))
    return slide.sum() / max(fric.sum(), 1), (fric & ~slide).sum() / max(fric.sum(), 1)


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_batched_kernel_equals_scalar(law, dem):
    """Trajectories, spins, springs, contact counts and energy accounts of the two
    kernels agree to round-off over 400 steps of a shaken, partly sliding box."""
    a = scene("scalar", law)
    b = scene("batched", law)
    for s in (a, b):
        s.run(steps=400, progress=False)
    slide, stick = sliding_share(b)
    assert slide > 0.01 and stick > 0.1, (slide, stick)
    ca, cb = a.counts(), b.counts()
    assert ca["pair_contacts"] == cb["pair_contacts"] > 2 * a.n
    assert ca["wall_contacts"] == cb["wall_contacts"] > 0
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-14)
    np.testing.assert_allclose(b.velocities, a.velocities, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.angular_velocities, a.angular_velocities, rtol=0,
                               atol=1e-7)
    pa, ha = dem.sorted_cards(a)
    pb, hb = dem.sorted_cards(b)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_allclose(hb, ha, rtol=0, atol=1e-14)
    # the springs of frictionless pairs stay empty in both
    mats = a.material_indices
    zero = (mats[pa[:, 0]] == 1) | ((pa[:, 1] >= 0) & (mats[np.maximum(pa[:, 1], 0)] == 1))
    assert np.all(hb[zero] == 0.0)
    ea, eb = a.energies(), b.energies()
    for key in ("kinetic", "rotational", "elastic", "damping", "friction",
                "boundary_work"):
        assert ea[key] != 0.0, key
        assert eb[key] == pytest.approx(ea[key], rel=1e-10), key
    assert abs(eb["closure_error"]) < 1e-3


def test_zero_tangential_stiffness_slides_without_spring():
    """The linear law with kt = 0 (kt_ratio = 0 for both materials): a sliding contact
    has no spring to carry the force, so the tangential force is zero (the scalar law's
    kt <= 0 branch); the batched kernel selects the same. (This scene also found the
    harmonic mean of two zero stiffnesses taken as 0/0 = NaN in hidem_materials: the
    run diverged at its first step in either kernel.)"""
    a = scene("scalar", "linear", kt_ratio=0.0)
    b = scene("batched", "linear", kt_ratio=0.0)
    for s in (a, b):
        s.run(steps=200, progress=False)
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-9)
    _, hb = b.cards()
    _, ha = a.cards()
    np.testing.assert_allclose(hb, ha, rtol=0, atol=1e-14)
    assert b.energies()["friction"] == pytest.approx(a.energies()["friction"], rel=1e-7,
                                                     abs=1e-18)


def test_force_evaluation_keeps_the_history(tmp_path):
    """A force-only evaluation (prepare after a restart: incr false) with springs in the
    cards gives the same forces in both kernels and leaves every spring as it was."""
    s = scene("batched")
    s.run(steps=300, progress=False)
    path = tmp_path / "c.h5"
    s.checkpoint(path)
    _, h0 = s.cards()
    out = {}
    for k in ("scalar", "batched"):
        r = hidem.Simulation.restart(path)
        r.kernel = k
        r.prepare()
        out[k] = (r.forces, r.torques, r.cards()[1])
        np.testing.assert_array_equal(out[k][2], h0)
    scale = np.abs(out["scalar"][0]).max()
    np.testing.assert_allclose(out["batched"][0], out["scalar"][0], rtol=0,
                               atol=1e-12 * scale)
    tscale = np.abs(out["scalar"][1]).max()
    np.testing.assert_allclose(out["batched"][1], out["scalar"][1], rtol=0,
                               atol=1e-12 * tscale)


def test_rolling_friction_runs_the_scalar_law():
    """Rolling resistance is not in the batch: such a scene takes the scalar path
    whatever the setting, so the two settings give the same bits."""
    a = scene("scalar", rolling=0.05, n=300)
    b = scene("batched", rolling=0.05, n=300)
    for s in (a, b):
        s.run(steps=150, progress=False)
    np.testing.assert_array_equal(b.positions, a.positions)


def test_divided_batched_equals_undivided():
    """The batched kernel in 8 sub-regions gives the undivided trajectory to round-off
    (each region fills its own batches; halo partners are batch entries like others)."""
    a = scene("batched", n=800)
    b = scene("batched", n=800)
    b.regions = (2, 2, 2)
    for s in (a, b):
        s.run(steps=300, progress=False)
    assert b.counts()["regions"] == 8
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-9)


def gas(kernel, seed=11, n=400):
    """A hot granular gas falling in a box: pairs meet and part all the time, so the
    candidate cards are rebuilt every few steps and the particles re-sorted often."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law="hertz", gravity=(0, 0, -9.81), sort_every=3)
    sim.kernel = kernel
    sim.set_guard(initial_overlap=0.3)   # spheres are added to the hot gas later on
    sim.skin = 2e-5                      # a thin skin: a rebuild every few steps
    sim.add_material(hidem.Material(young=1e7, restitution=0.7, friction=0.4))
    hi = (0.03, 0.03, 0.03)
    sim.add_walls(hidem.box((0, 0, 0), hi))
    pos, r = hidem.packing.random_box(n, ("uniform", 0.001, 0.0015), (0, 0, 0), hi,
                                      rng=seed)
    sim.add_particles(pos, r, velocities=rng.normal(0, 0.5, (n, 3)),
                      angular_velocities=rng.normal(0, 50.0, (n, 3)))
    return sim


def test_pool_order_walk_follows_every_card_change(tmp_path):
    """The undivided batched walk reads the pool in memory order, each card naming its
    owner (hidem_cards, chain_owners); the scalar kernel walks the chains. Whatever
    changes the cards -- rebuilds that take and return cards, spatial sorts that move
    them and renumber the particles, particles added, a restart from a checkpoint -- the
    two must go on giving the same run to round-off (a stale owner would put a contact's
    force on the wrong particle: millimetres within a few steps)."""
    runs = {}
    for k in ("scalar", "batched"):
        s = gas(k)
        s.run(steps=150, progress=False)
        # six more spheres where there is room (a margin of 0.5 mm: the choice cannot
        # depend on round-off)
        rng = np.random.default_rng(4)
        cand = rng.uniform(0.002, 0.028, (400, 3))
        gap = np.linalg.norm(cand[:, None, :] - s.positions[None, :, :], axis=2) \
            - s.radii[None, :]
        cand = cand[gap.min(axis=1) > 0.0015]
        keep = [cand[0]]
        for c in cand[1:]:
            if len(keep) < 6 and np.linalg.norm(np.array(keep) - c, axis=1).min() > 0.003:
                keep.append(c)
        assert len(keep) == 6
        s.add_particles(np.array(keep), np.full(6, 0.001))
        s.run(steps=100, progress=False)
        path = tmp_path / f"{k}.h5"
        s.checkpoint(path)
        s = hidem.Simulation.restart(path)
        s.kernel = k
        s.run(steps=100, progress=False)
        runs[k] = s
    a, b = runs["scalar"], runs["batched"]
    assert a.counts()["rebuilds"] > 100
    assert a.counts()["pair_contacts"] > 0.05 * a.n
    # the gas is chaotic: round-off grows by about 10x per 30 steps here, from 1e-18 m;
    # 1e-9 m is still a millionth of a radius, a misplaced force moves spheres by far more
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.velocities, a.velocities, rtol=0, atol=1e-5)


def test_bad_kernel_is_refused():
    s = scene("batched", n=50)
    with pytest.raises(ValueError, match="kernel"):
        s.kernel = "simd"
    assert s.kernel == "batched"
