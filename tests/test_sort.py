"""Spatial sorting of the particles and compaction of the cards (fortran/hidem_sort.f90).

The core reorders particles along a Z-curve and moves the cards into walk order; a
script must not notice anything but round-off: its arrays keep its order, ids and
contact histories follow the particles, and trajectories agree with an unsorted run.
"""

from __future__ import annotations

import numpy as np
import pytest

import hidem


def scene(sort_every, seed=5, n=800):
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law="hertz", gravity=(0, 0, -9.81), sort_every=sort_every)
    sim.add_material(hidem.Material(young=1e7, restitution=0.5, friction=0.5,
                                    rolling_friction=0.05))
    s = (n / 800) ** (1 / 3)
    hi = (0.04 * s, 0.04 * s, 0.08 * s)
    sim.add_walls(hidem.box((0, 0, 0), hi))
    pos, r = hidem.packing.random_box(n, ("uniform", 0.001, 0.002), (0, 0, 0), hi,
                                      rng=seed)
    order = rng.permutation(n)                     # a deliberately scattered order
    sim.add_particles(pos[order], r[order], ids=np.arange(n)[order] + 1000,
                      velocities=rng.normal(0, 0.2, (n, 3)))
    return sim, pos[order], r[order]


def test_user_order_and_ids_survive_sorting():
    sim, pos0, r0 = scene(sort_every=7)
    ids0 = sim.ids.copy()
    sim.run(steps=300, progress=False)
    assert sim.counts()["rebuilds"] > 3
    np.testing.assert_array_equal(sim.ids, ids0)
    np.testing.assert_array_equal(sim.radii, r0)
    # positions come back in the order they were given: each particle moved little
    assert np.abs(sim.positions - pos0).max() < 0.02


def test_sorting_changes_only_round_off(dem):
    """Sorting every 7 steps (about every rebuild) against never: the same trajectory to
    1e-12 m over a short horizon (only the order of the force sums differs), and the
    same cards with the same history (reported from the lower user index's side)."""
    a, _, _ = scene(sort_every=0)
    b, _, _ = scene(sort_every=7)
    a.run(steps=400, progress=False)
    b.run(steps=400, progress=False)
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.angular_velocities, a.angular_velocities, rtol=0,
                               atol=1e-7)
    pa, ha = dem.sorted_cards(a)
    pb, hb = dem.sorted_cards(b)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=1e-12)
    assert a.energies()["closure_error"] == pytest.approx(
        b.energies()["closure_error"], rel=1e-6, abs=1e-15)


def test_pool_is_compacted_in_walk_order():
    """After a sort the cards fill the pool from its first slot on: the pool holds no
    more blocks than the cards need (one block of 4096 cards at most spare)."""
    sim, _, _ = scene(sort_every=1, n=3000)
    sim.run(steps=50, progress=False)
    c = sim.counts()
    assert c["pool_blocks"] <= c["cards"] // 4096 + 2


def test_bad_sort_every():
    with pytest.raises(ValueError, match="sort_every"):
        hidem.Simulation(sort_every=-1)
