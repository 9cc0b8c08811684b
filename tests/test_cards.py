"""Contact candidate cards (HiDEM's linked list, hidem_cards / hidem_cells): the card list
equals an O(N^2) search, survives rebuilds with its history, recycles its pool, and the
internal division changes nothing but round-off.

The candidates are, by definition (hidem_cells, sim_rebuild), the particle pairs with
gap |x_i - x_j| - r_i - r_j < skin and the sphere-wall pairs with gap < skin, at the
positions of the LAST rebuild. A rebuild happens inside a step after the drift, and the
second half kick only changes velocities, so right after a step whose counts()["rebuilds"]
went up, sim.positions are those rebuild positions: that is where the list is compared
with the brute force exactly. Between rebuilds every touching pair must still be a card
(the Verlet-list guarantee: nothing moved more than skin / 2).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import hidem

MAT = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=0.7,
                     friction=0.4)


def _box_walls(lo, hi, cylinder=True):
    """Six planes and, optionally, a finite drum around the box (radius = half the
    diagonal of its cross-section: it touches no sphere but comes within the skin of the
    ones in the vertical edges)."""
    walls = hidem.box(lo, hi)
    if cylinder:
        c = 0.5 * (np.asarray(lo) + np.asarray(hi))
        half = 0.5 * (np.asarray(hi) - np.asarray(lo))
        walls.append(hidem.Cylinder(c, (0, 0, 1), float(np.hypot(half[0], half[1])),
                                    half_length=float(half[2]), inside=True))
    return walls


def _scene(dem, rng, n, ratio, skin_fraction, regions, gravity=(0, 0, 0), speed=0.0,
           cylinder=True, law="hertz"):
    rmin = 1e-3
    pos, r, lo, hi = dem.polydisperse_box(rng, n, rmin, ratio)
    walls = _box_walls(lo, hi, cylinder)
    sim = hidem.Simulation(law=law, dt="auto", regions=regions, gravity=gravity)
    sim.add_material(MAT)
    sim.add_walls(walls)
    vel = rng.normal(0.0, speed, (n, 3)) if speed else None
    sim.add_particles(pos, r, velocities=vel)
    sim.skin = skin_fraction * rmin
    return sim, walls


# ---------------------------------------------------------------------------------------
# the card list against brute force
# ---------------------------------------------------------------------------------------

@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(2, 250), ratio=st.floats(1.0, 10.0),
       skin_fraction=st.floats(0.01, 3.0), regions=st.sampled_from([1, 8, 27]),
       seed=st.integers(0, 2 ** 32 - 1))
def test_cards_equal_brute_force_before_any_step(dem, n, ratio, skin_fraction, regions,
                                                  seed):
    """Random polydisperse scenes (radii log-uniform over a size ratio up to 10, RSA in a
    box of planes plus a drum), any skin: the cards after prepare() are exactly the
    brute-force candidate set, without duplicates."""
    rng = np.random.default_rng(seed)
    sim, walls = _scene(dem, rng, n, ratio, skin_fraction, regions)
    sim.prepare()
    cards = dem.card_set(sim)
    brute = dem.brute_candidates(sim.positions, sim.radii, sim.skin, walls)
    assert cards == brute, (sorted(brute - cards)[:5], sorted(cards - brute)[:5])
    assert sim.counts()["cards"] == len(brute)
    # pairs are owned by the lower index (each pair once)
    ij, _ = sim.cards()
    pp = ij[ij[:, 1] >= 0]
    assert np.all(pp[:, 0] < pp[:, 1])


@pytest.mark.parametrize("regions", [1, 8])
def test_cards_equal_brute_force_after_rebuilds(dem, rng, regions):
    """A flowing scene (gravity, random velocities up to ~1 m/s, 300 spheres of size
    ratio 5, skin 0.3 r_min): 500 steps and about 150 rebuilds. After every rebuild
    the list equals brute force on the rebuild positions; at every step every touching
    pair is a card. (The run is as long as it takes for 150 rebuilds: dt="auto" follows
    the critical-step estimate.)"""
    sim, walls = _scene(dem, rng, 300, 5.0, 0.3, regions, gravity=(0, 0, -9.81),
                        speed=0.5, cylinder=False)
    sim.prepare()
    state = {"last": sim.counts()["rebuilds"], "checked": 0, "missed": [], "diff": []}
    r = sim.radii

    def obs(s):
        pos = s.positions
        cards = dem.card_set(s)
        missing = dem.touching(pos, r, walls) - cards
        if missing:
            state["missed"].append((s.step, sorted(missing)[:3]))
        c = s.counts()["rebuilds"]
        if c != state["last"]:
            state["last"] = c
            state["checked"] += 1
            brute = dem.brute_candidates(pos, r, s.skin, walls)
            if cards != brute:
                state["diff"].append((s.step, sorted(brute - cards)[:3],
                                      sorted(cards - brute)[:3]))

    sim.attach(obs, every=1)
    while state["checked"] < 150 and sim.step < 5000:
        sim.run(steps=100, progress=False)
    assert state["checked"] >= 50, "too few rebuilds for the test to mean anything"
    assert not state["diff"], state["diff"][:3]
    assert not state["missed"], state["missed"][:3]
    c = sim.counts()
    assert c["cards_added"] > c["cards"] and c["cards_removed"] > 0


# ---------------------------------------------------------------------------------------
# history across rebuilds
# ---------------------------------------------------------------------------------------

def _history_scene(skin):
    """Two persistent frictional contacts under gravity (Hertz, mu = 0.5):
    a sphere sliding with backspin on the plane z = 0 (wall card: the spring sits at the
    Coulomb limit, xi = mu fn / kt), and a sphere resting 10 degrees off the apex of a big
    prescribed sphere that moves sideways at 5 cm/s (pair card: the spring carries
    m g sin 10deg). Both move far more than the skin, so small skins rebuild often."""
    g = 9.81
    mat = hidem.Material(young=1e8, poisson=0.25, density=2500.0, restitution=0.5,
                         friction=0.5)
    sim = hidem.Simulation(law="hertz", dt=1.0, gravity=(0, 0, -g))
    k = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    es = 1.0 / (2 * (1 - 0.25 ** 2) / 1e8)          # E* of a like pair
    ra, rb, rc = 0.005, 0.02, 0.004
    ma = 4 / 3 * math.pi * ra ** 3 * 2500.0
    mc = 4 / 3 * math.pi * rc ** 3 * 2500.0
    es_wall = 1e8 / (1 - 0.25 ** 2)
    da = (ma * g / (4 / 3 * es_wall * math.sqrt(ra))) ** (2 / 3)
    th = math.radians(10.0)
    rstar = rb * rc / (rb + rc)
    dc = (mc * g * math.cos(th) / (4 / 3 * es * math.sqrt(rstar))) ** (2 / 3)
    b = np.array([0.3, 0.0, 0.1])
    n_c = np.array([math.sin(th), 0.0, math.cos(th)])
    c = b + (rb + rc - dc) * n_c
    sim.add_particles([[0, 0, ra - da], b, c], [ra, rb, rc], material=k,
                      velocities=[[0.3, 0, 0], [0.05, 0, 0], [0.05, 0, 0]],
                      angular_velocities=[[0, -200.0, 0], [0, 0, 0], [0, 0, 0]],
                      fixed=[False, True, False])
    sim.skin = skin
    sim.dt = 0.1 * sim.critical_dt
    return sim


def test_history_survives_rebuilds(dem):
    """The same two contacts with skin 0.02 mm (a rebuild every few steps) and 2 mm
    (rarely). Cards that survive a rebuild keep their history untouched and the cards
    that are not touching add nothing, so the tangential springs and the trajectories
    must agree to round-off (asserted 1e-12 relative; they are in fact bit-identical),
    with the springs non-zero throughout."""
    runs = {}
    for skin in (2e-5, 2e-3):
        sim = _history_scene(skin)
        rows = []

        def obs(s, rows=rows):
            ij, h = s.cards()
            key = {tuple(p): hh[:3].copy() for p, hh in zip(ij.tolist(), h)}
            rows.append((s.positions, key[(0, -1)], key[(1, 2)]))

        sim.attach(obs, every=5)
        sim.run(steps=3000, progress=False)
        runs[skin] = (rows, sim.counts()["rebuilds"], sim)
    (small, n_small, sim), (large, n_large, _) = runs[2e-5], runs[2e-3]
    assert n_small >= 100 and n_small > 10 * n_large, (n_small, n_large)
    assert len(small) == len(large) == 600
    for (pa, wa, qa), (pb, wb, qb) in zip(small, large):
        assert np.linalg.norm(wa) > 0 and np.linalg.norm(qa) > 0
        assert np.allclose(wa, wb, rtol=1e-12, atol=0)
        assert np.allclose(qa, qb, rtol=1e-12, atol=0)
        assert np.allclose(pa, pb, rtol=1e-12, atol=0)
    # the sliding sphere's spring holds the Coulomb limit: kt |xi| = |F_t| = mu F_n, with
    # Mindlin's kt = 8 G* sqrt(R delta), G* = G / (2 - nu) against a rigid wall
    f = sim.forces[0]
    assert np.hypot(f[0], f[1]) == pytest.approx(0.5 * f[2], rel=1e-9)
    ra = sim.radii[0]
    delta = ra - sim.positions[0, 2]
    gstar = 1e8 / (2 * 1.25) / (2 - 0.25)
    kt = 8 * gstar * math.sqrt(ra * delta)
    assert kt * np.linalg.norm(small[-1][1]) == pytest.approx(np.hypot(f[0], f[1]), rel=1e-6)


def test_forced_rebuild_keeps_history(dem):
    """A rebuild forced between chunks (re-assigning the positions, which also makes the
    next run re-evaluate the forces) keeps every card and its history exactly: the
    force-only evaluation must not touch the springs."""
    sim = _history_scene(2e-3)
    sim.run(steps=500, progress=False)
    ij0, h0 = sim.cards()
    n0 = sim.counts()["rebuilds"]
    sim.positions = sim.positions
    sim.prepare()
    ij1, h1 = sim.cards()
    assert sim.counts()["rebuilds"] == n0 + 1
    assert np.array_equal(ij0, ij1)
    assert np.array_equal(h0, h1)
    springs = {tuple(p): np.linalg.norm(h[:3]) for p, h in zip(ij0.tolist(), h0)}
    assert springs[(0, -1)] > 0 and springs[(1, 2)] > 0   # both contacts hold springs


def test_pool_is_recycled(dem, rng):
    """1500 spheres flipped between two unrelated random packings 120 times (each flip
    re-assigns the positions, so the next run rebuilds and nearly every card is replaced).
    Over 100+ rebuilds the pool keeps its block count while cards_added grows by far more
    than the cards the blocks hold: removed cards are reused, none leak."""
    n, rmin = 1500, 1e-3
    pa, r, lo, hi = dem.polydisperse_box(rng, n, rmin, 3.0, fraction=0.25)
    pb = hidem.packing.random_box(n, r, lo, hi, rng=rng)[0]
    sim = hidem.Simulation(law="hertz", dt="auto")
    sim.add_material(MAT)
    sim.add_particles(pa, r)
    sim.skin = 0.5 * rmin
    sim.run(steps=0, progress=False)
    sim.positions = pb
    sim.run(steps=0, progress=False)
    c0, m0 = sim.counts(), sim.memory()
    for k in range(120):
        sim.positions = pa if k % 2 == 0 else pb
        sim.run(steps=0, progress=False)
        c = sim.counts()
        assert c["pool_blocks"] == c0["pool_blocks"]
        assert sim.memory()["card_pool"] == m0["card_pool"]
        if k % 40 == 0:
            assert dem.card_set(sim) == dem.brute_candidates(sim.positions, r, sim.skin)
    assert c["rebuilds"] - c0["rebuilds"] == 120
    per_block = 4096
    assert c["cards_added"] - c0["cards_added"] > 20 * per_block * c0["pool_blocks"]
    assert c["cards"] <= per_block * c["pool_blocks"]
    assert sim.memory()["cards_in_use"] == c["cards"]


# ---------------------------------------------------------------------------------------
# the internal division
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("regions", [8, 27, 64, (5, 1, 1), (1, 2, 3)])
def test_division_changes_nothing_but_round_off(dem, regions):
    """The same dense flowing scene (400 spheres, size ratio 5, gravity, friction) with
    sim.regions = 1 and divided: identical card sets at the start and after 300 steps,
    and positions equal within 1e-10 of the box size. Only the order in which pair forces
    are summed differs (owned / halo buffers), a ~1e-16 relative difference per step that
    the contact dynamics amplifies (measured 1e-14 after 400 steps); 1e-10 leaves four
    orders of magnitude and still catches any missed or doubled force (~1e-3)."""
    sims = []
    for reg in (1, regions):
        rng = np.random.default_rng(dem.SEED)
        sim, walls = _scene(dem, rng, 400, 5.0, 0.3, reg, gravity=(0, 0, -9.81),
                            speed=0.5, cylinder=False)
        sim.prepare()
        sims.append(sim)
    a, b = sims
    assert b.counts()["regions"] == (regions if isinstance(regions, int) else
                                     int(np.prod(regions)))
    assert dem.card_set(a) == dem.card_set(b)
    side = float(walls[1].point[0])
    for _ in range(3):
        a.run(steps=100, progress=False)
        b.run(steps=100, progress=False)
        assert np.abs(a.positions - b.positions).max() <= 1e-10 * side
        assert np.abs(a.velocities - b.velocities).max() <= 1e-8 * \
            np.abs(a.velocities).max()
    assert a.counts()["pair_contacts"] > 20
    assert a.counts()["rebuilds"] == b.counts()["rebuilds"]
    assert dem.card_set(a) == dem.card_set(b)
    ea, eb = a.energies(), b.energies()
    assert eb["kinetic"] == pytest.approx(ea["kinetic"], rel=1e-9)
    assert eb["elastic"] == pytest.approx(ea["elastic"], rel=1e-6, abs=1e-12 * ea["reference"])
