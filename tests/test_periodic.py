"""Periodic boundaries (fortran/hidem_periodic.f90, hidem/periodic.py).

A periodic image is a halo copy shifted by the box vector; its forces go back to the
owner through the division's boundary message. What is held here: a pair across a face
gives the force bits of the same pair in the interior (when the shift is exact in binary,
so that both see the same relative vector), its tangential history crosses with it, no
pair is counted twice even with the thinnest box allowed, positions stay in the box with
image counts for unwrapped motion, the division / threads / kernels / restart / program
give the results they give without periodic faces, and bad input is refused.
"""

from __future__ import annotations

import numpy as np
import pytest

import hidem
from hidem import checkpoint as ckpt
from hidem.io.program import read_snapshot, run_program, write_program_input

MAT = hidem.Material(young=1e7, restitution=0.6, friction=0.5, kn=2e3)

# a pair in a unit box; every coordinate below and every sum with the box length is a
# short binary fraction, so the shifts by the box vector are exact
R = 0.0625
D = np.array([0.109375, 0.03125, -0.015625])       # b - a: overlap 0.16 R
VA, VB = np.array([0.25, -0.125, 0.5]), np.array([-0.5, 0.25, 0.125])
WA, WB = np.array([1.0, 2.0, -3.0]), np.array([-2.0, 0.5, 1.0])
PLACES = {
    "interior": (np.array([0.4375, 0.5, 0.5]), np.zeros(3)),
    "x face": (np.array([0.9375, 0.5, 0.5]), np.array([-1.0, 0, 0])),
    "y face": (np.array([0.5, 0.984375, 0.5]), np.array([0, -1.0, 0])),
    "z face": (np.array([0.5, 0.5, 0.0078125]), np.array([0, 0, 1.0])),
    "xy edge": (np.array([0.9375, 0.984375, 0.5]), np.array([-1.0, -1.0, 0])),
}


def pair_sim(place, periodic=True, regions=1, kernel="batched"):
    a, shift = PLACES[place]
    sim = hidem.Simulation(law="hertz", dt=2e-5, skin=0.015625, sort_every=0,
                           initial_overlap=0.2, regions=regions,
                           periodic=(True, True, True) if periodic else None,
                           box=((0, 0, 0), (1, 1, 1)) if periodic else None)
    sim.kernel = kernel
    sim.add_material(MAT)
    sim.add_particles(np.array([a, a + D + shift]), np.array([R, R]),
                      velocities=np.array([VA, VB]), angular_velocities=np.array([WA, WB]))
    return sim


@pytest.mark.parametrize("kernel", ["batched", "scalar"])
@pytest.mark.parametrize("place", ["x face", "y face", "z face", "xy edge"])
def test_pair_across_a_face_has_the_force_bits_of_the_interior_pair(place, kernel):
    ref = pair_sim("interior", periodic=False, kernel=kernel)
    ref.run(steps=0, progress=False)
    inner = pair_sim("interior", kernel=kernel)
    inner.run(steps=0, progress=False)
    sim = pair_sim(place, kernel=kernel)
    sim.run(steps=0, progress=False)
    assert np.all(ref.forces != 0)
    for other in (inner, sim):
        np.testing.assert_array_equal(other.forces, ref.forces)
        np.testing.assert_array_equal(other.torques, ref.torques)
    assert sim.counts()["pair_contacts"] == 1


@pytest.mark.parametrize("place", ["x face", "xy edge"])
def test_history_crosses_the_face_with_the_pair(place):
    """Over 150 steps of one contact (it slides and rolls) the pair across the face follows the
    interior pair: the positions start with other roundings (another binade), so they
    agree to round-off (1e-12 m on a 6 cm sphere), and the tangential spring (the card's
    history) agrees too: a history lost at the face would differ by its whole size."""
    ref = pair_sim("interior")
    sim = pair_sim(place)
    for s in (ref, sim):
        s.run(steps=150, progress=False)
    assert ref.counts()["pair_contacts"] == 1 == sim.counts()["pair_contacts"]
    shift = PLACES[place][1]
    _, hr = ref.cards()
    _, hs = sim.cards()
    assert np.max(np.abs(hr[0, :3])) > 1e-5          # the spring is loaded
    np.testing.assert_allclose(hs[0, :3], hr[0, :3], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(sim.forces, ref.forces, rtol=1e-9)
    ds = sim.unwrapped_positions[1] - sim.unwrapped_positions[0]
    dr = ref.positions[1] - ref.positions[0]
    np.testing.assert_allclose(ds - shift, dr, rtol=0, atol=1e-12)


def brute_touching(pos, r, length):
    """Touching pairs (i < j) by the nearest periodic image, O(n^2)."""
    d = pos[:, None, :] - pos[None, :, :]
    d -= np.round(d / length) * length
    dist = np.sqrt((d ** 2).sum(-1))
    i, j = np.nonzero(np.triu(dist < r[:, None] + r[None, :], 1))
    return set(zip(i.tolist(), j.tolist()))


def dense_gas(n, length, rng, regions=1, threads=1, r=0.005, skin=0.001, speed=1.0,
              kernel="batched", law="hertz", sort_every=1000):
    sim = hidem.Simulation(law=law, dt=1e-5, skin=skin, regions=regions, threads=threads,
                           periodic=(True, True, True), box=((0, 0, 0), length),
                           sort_every=sort_every)
    sim.kernel = kernel
    sim.add_material(MAT)
    lo, hi = np.full(3, r), np.asarray(length) - r
    pos, rad = hidem.packing.random_box(n, ("uniform", 0.8 * r, r), lo, hi, rng=rng)
    sim.add_particles(pos, rad, velocities=rng.normal(0, speed, (n, 3)))
    return sim


@pytest.mark.parametrize("regions", [1, 2, (2, 2, 1)])
def test_no_duplicate_pairs_in_the_thinnest_box(regions, rng):
    """x is exactly 2 (2 r_max + skin) across (one or two cells of the transient grid),
    y and z a little more: the touching contacts the force phase counts, and those the
    contacts report, are exactly the pairs touching by the nearest image, once each."""
    r, skin = 0.01, 0.002
    lx = 2 * (2 * r + skin)
    box = np.array([lx, 0.16, 0.16])
    sim = dense_gas(30, box, rng, regions=regions, r=r, skin=skin, speed=2.0)
    touched = set()
    for _ in range(20):
        sim.run(steps=25, progress=False)
        pos, rad = sim.positions, sim.radii
        ref = brute_touching(pos, rad, box)
        touched |= ref
        c = sim.contacts()
        got = [tuple(sorted(p)) for p in zip(c["i"].tolist(), c["j"].tolist()) if p[1] >= 0]
        assert len(got) == len(set(got))
        assert set(got) == ref
        ij, _ = sim.cards()
        pairs = [tuple(sorted(p)) for p in ij.tolist()]
        assert len(pairs) == len(set(pairs))
    assert len(touched) >= 5 and sim.counts()["rebuilds"] > 3
    # Newton's third law through the boundary message
    f = sim.forces
    assert np.max(np.abs(f.sum(axis=0))) <= 1e-12 * np.max(np.abs(f))


def test_box_thinner_than_two_reaches_is_refused_with_the_figure():
    r, skin = 0.01, 0.002
    need = 2 * (2 * r + skin)
    sim = hidem.Simulation(dt=1e-5, skin=skin, periodic=(False, True, False),
                           box=((0, 0, 0), (1, need * 0.99, 1)))
    sim.add_material(MAT)
    sim.add_particles([[0.5, 0.01, 0.5], [0.3, 0.01, 0.5]], [r, r])
    pos = sim.positions
    with pytest.raises(hidem.HidemError, match=r"periodic box along y is .* thinner than "
                       r"2 \(2 r_max \+ skin\) =  ?4\.40000E-02 m"):
        sim.run(steps=1, progress=False)
    assert sim.step == 0
    np.testing.assert_array_equal(sim.positions, pos)


def test_positions_wrap_and_images_count_the_crossings():
    """Free particles crossing the faces many times: the positions read are inside the
    box (the core wraps at its rebuilds; what is read between two is shown as the next
    wrap will leave it), the image counts are the box lengths crossed, and position +
    images L is the straight line."""
    L = np.array([0.2, 0.3, 0.25])
    sim = hidem.Simulation(dt=1e-4, skin=0.004, periodic=(True, False, True),
                           box=((0, -1, 0), (L[0], 1, L[2])))
    sim.add_material(MAT)
    x0 = np.array([[0.05, 0.0, 0.05], [0.15, 0.5, 0.21]])
    v = np.array([[3.0, 0.5, -2.0], [-1.5, 0.0, 4.0]])
    sim.add_particles(x0, [0.01, 0.01], velocities=v)
    sim.run(steps=2000, progress=False)
    t = sim.time
    pos = sim.positions
    assert np.all(pos[:, [0, 2]] >= 0) and np.all(pos[:, [0, 2]] < L[[0, 2]])
    img = sim.images
    crossed = np.floor((x0 + v * t) / np.array([L[0], 1.0, L[2]])).astype(int)
    crossed[:, 1] = 0
    np.testing.assert_array_equal(img, crossed)
    assert np.abs(img).sum() >= 8
    # every step's view, between the rebuilds too
    for _ in range(30):
        sim.run(steps=7, progress=False)
        p = sim.positions
        assert np.all(p[:, [0, 2]] >= 0) and np.all(p[:, [0, 2]] < L[[0, 2]])
        np.testing.assert_allclose(sim.unwrapped_positions, x0 + v * sim.time, rtol=0,
                                   atol=1e-9)


def test_division_threads_and_kernels_agree_with_the_undivided_run(rng, dem):
    """A dense periodic gas: the divided runs (2 and 8 regions, 1 and 2 threads) and the
    scalar kernel, and a spatial sort every 40 steps, follow the undivided batched run to
    round-off over 300 steps (the sums
    of a particle's forces are taken in another order: ~1e-16 relative, grown far less
    than 1e-12 m over this horizon), with the same cards; threads change nothing."""
    seed = int(rng.integers(1 << 30))
    runs = {}
    for key, kw in {"ref": {}, "r2": {"regions": (2, 1, 1)},
                    "r8": {"regions": 8}, "r8t2": {"regions": 8, "threads": 2},
                    "scalar": {"kernel": "scalar"},
                    "sort": {"regions": 8, "sort_every": 40}}.items():
        sim = dense_gas(300, (0.12, 0.12, 0.12), np.random.default_rng(seed), **kw)
        sim.run(steps=300, progress=False)
        runs[key] = sim
    ref = runs["ref"]
    assert ref.counts()["pair_contacts"] > 0
    pa, ha = dem.sorted_cards(ref)
    for key in ("r2", "r8", "scalar", "sort"):
        np.testing.assert_allclose(runs[key].positions, ref.positions, rtol=0, atol=1e-12)
        np.testing.assert_allclose(runs[key].velocities, ref.velocities, rtol=0, atol=1e-9)
        pb, hb = dem.sorted_cards(runs[key])
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_allclose(ha, hb, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(runs["r8t2"].positions, runs["r8"].positions)
    np.testing.assert_array_equal(runs["r8t2"].velocities, runs["r8"].velocities)


def test_energy_ledger_closes_across_the_faces(rng):
    """The elastic energy of the pairs across faces is in the ledger: the closure error
    is the integration error of the dashpot's account, first order in dt (the same size,
    8e-5 J here, as the same gas in a walled box), so halving dt halves it; a term
    missing at the faces would not shrink with dt."""
    seed = int(rng.integers(1 << 30))
    err = []
    for dt in (1e-5, 5e-6):
        sim = dense_gas(200, (0.1, 0.1, 0.1), np.random.default_rng(seed), speed=0.5)
        sim.dt = dt
        sim.run(duration=0.01, progress=False)
        e = sim.energies()
        err.append(abs(e["closure_error"]))
        assert err[-1] < 2e-3 * e["reference"]
    assert err[1] < 0.6 * err[0]


def test_restart_continues_bit_for_bit(tmp_path, rng):
    sim = dense_gas(200, (0.1, 0.1, 0.1), rng, regions=(2, 1, 1))
    sim.run(steps=300, progress=False)
    path = tmp_path / "per.ckpt"
    sim.checkpoint(path)
    d = ckpt.read(path)
    assert d["version"] == 3 and d["periodic"] is not None
    assert list(d["periodic"]["axis"]) == [True, True, True]
    assert len(d["periodic"]["halo_shift"]) == len(d["division"]["halo_list"])
    # the Python encoder writes the same bytes
    assert ckpt._encode(d) == path.read_bytes()
    sim.run(steps=300, progress=False)
    back = hidem.Simulation.restart(path)
    assert back.periodic == (True, True, True)
    back.run(steps=300, progress=False)
    for name in ("positions", "velocities", "angular_velocities", "forces", "images"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sim, name))


def test_python_and_program_agree_bit_for_bit(tmp_path, rng):
    sim = dense_gas(150, (0.1, 0.08, 0.1), rng, regions=(2, 1, 1))
    sim.shear_rate = 0.0
    nml = write_program_input(sim, tmp_path, steps=400)
    assert "&periodic" in nml.read_text()
    sim.run(steps=400, progress=False)
    res = run_program(nml, timeout=120)
    snap = read_snapshot(res.final)
    np.testing.assert_array_equal(snap["position"], sim.positions)
    np.testing.assert_array_equal(snap["velocity"], sim.velocities)
    np.testing.assert_array_equal(snap["angular_velocity"], sim.angular_velocities)


# ---- bad input ----------------------------------------------------------------------

def test_bad_input_is_refused_before_anything_changes():
    with pytest.raises(ValueError, match="needs box"):
        hidem.Simulation(periodic=(True, False, False))
    with pytest.raises(ValueError, match="lo < hi"):
        hidem.Simulation(periodic=(True, False, False), box=((0, 0, 0), (-1, 1, 1)))
    with pytest.raises(ValueError, match="3 booleans"):
        hidem.Simulation(periodic=(True, False), box=((0, 0, 0), (1, 1, 1)))
    with pytest.raises(ValueError, match="periodic is None"):
        hidem.Simulation(box=((0, 0, 0), (1, 1, 1)))
    sim = hidem.Simulation(periodic=(True, False, True), box=((0, 0, 0), (1, 1, 1)))
    with pytest.raises(hidem.HidemError, match="needs x and y periodic"):
        sim.shear_rate = 1.0
    assert sim.shear_rate == 0.0
    with pytest.raises(ValueError, match="lo < hi"):
        sim.set_periodic((True, True, True), ((0, 0, 0), (1, 0, 1)))
    assert sim.periodic == (True, False, True)
    np.testing.assert_array_equal(sim.box[1], [1, 0, 1])


def test_a_wall_cutting_a_periodic_face_is_refused():
    sim = hidem.Simulation(dt=1e-5, skin=0.002, periodic=(True, False, False),
                           box=((0, 0, 0), (1, 1, 1)))
    sim.add_material(MAT)
    sim.add_particles([[0.5, 0.5, 0.5]], [0.01])
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))        # parallel to x: allowed
    sim.run(steps=1, progress=False)
    sim.add_wall(hidem.Plane((0.5, 0, 0), (1, 0, 1)))
    with pytest.raises(hidem.HidemError, match="wall 1 cuts the periodic faces along x"):
        sim.run(steps=1, progress=False)
    assert sim.step == 1


# ---- Lees-Edwards shear ------------------------------------------------------------

def periodic_gas(n, r, length, rng):
    """n spheres (radii uniform in [0.8 r, r]) placed uniformly in the periodic cube
    [0, length)^3, none overlapping another's nearest image (random sequential addition;
    a packing kept off the faces would leave a thin layer of low density there)."""
    rad = rng.uniform(0.8 * r, r, n)
    pos = np.empty((0, 3))
    while len(pos) < n:
        x = rng.uniform(0, length, 3)
        d = pos - x
        d -= np.round(d / length) * length
        if len(pos) == 0 or np.min((d ** 2).sum(1)) > (2 * r) ** 2:
            pos = np.vstack([pos, x])
    return pos, rad


def sheared_gas(n=300, r=0.003, rate=10.0, length=0.1, seed=5, e=0.9, mu=0.3):
    """A dilute frictional gas (solid fraction 0.03) in a periodic cube under
    Lees-Edwards shear at ``rate`` [1/s], started on the linear profile."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law="hertz", dt="auto", skin=0.001, periodic=(True, True, True),
                           box=((0, 0, 0), (length,) * 3))
    sim.add_material(hidem.Material(young=1e7, restitution=e, friction=mu, kn=2e3))
    pos, rad = periodic_gas(n, r, length, rng)
    v = rng.normal(0, 0.02, (n, 3))
    v[:, 0] += rate * (pos[:, 1] - length / 2)
    sim.add_particles(pos, rad, velocities=v)
    sim.shear_rate = rate
    return sim


def shear_profile(sim, duration, every=0.001, nb=10):
    """Time-averaged mean x velocity [m/s] and mean y [m] of the particles in nb slabs
    across y."""
    L = sim.box[1][1] - sim.box[0][1]
    su, sy, cnt = np.zeros(nb), np.zeros(nb), np.zeros(nb)
    for _ in range(int(round(duration / every))):
        sim.run(duration=every, progress=False)
        p = sim.positions
        # a particle out of the box by < skin/2 (wrapped, and its velocity remapped, at
        # the next rebuild) counts in the slab beside the face it crossed
        y = p[:, 1]
        b = np.clip(np.floor(y / L * nb).astype(int), 0, nb - 1)
        np.add.at(su, b, sim.velocities[:, 0])
        np.add.at(sy, b, y)
        np.add.at(cnt, b, 1)
    return su / cnt, sy / cnt


def test_lees_edwards_gas_has_the_linear_profile_without_a_jump():
    """After a strain of 1 the time-averaged profile over a strain of 4 is u = rate y:
    the fitted slope and every slab, the two beside the sliding face included (a wrong
    velocity remap at the face shows as a jump there), within 2 % of rate L. The slab
    means carry the gas's slow fluctuations: over seeds 5-7 (300 or 600 spheres) the
    slope error was -1.4 % to +0.1 % and the largest slab deviation 0.8 % to 1.9 %, so
    2 % is the bound a correct code keeps (a missing velocity offset or remap gives
    jumps of order 100 %); the ledger closes with the images' work as boundary work."""
    rate, L = 10.0, 0.1
    sim = sheared_gas(n=600, rate=rate, length=L, seed=6)
    sim.run(duration=0.1, progress=False)
    u, y = shear_profile(sim, 0.4, every=0.002)
    slope, icpt = np.polyfit(y, u, 1)
    assert abs(slope - rate) < 0.02 * rate
    resid = u - (rate * y + np.mean(u - rate * y))
    assert np.max(np.abs(resid)) < 0.02 * rate * L
    # through the sliding face: bottom slab + rate L against the top slab
    jump = (u[0] + rate * L - u[-1]) - rate * (y[0] + L - y[-1])
    assert abs(jump) < 0.02 * rate * L
    e = sim.energies()
    assert e["boundary_work"] > 0
    assert abs(e["closure_error"]) < 1e-2 * e["boundary_work"]


def test_lees_edwards_pair_across_the_sliding_face_is_the_interior_pair():
    """A pair across the y face under shear: the image above moves rate L faster and is
    displaced by the offset rate L t; it collides as the interior pair whose lower
    sphere has that velocity and displacement (force bits equal at the start, round-off
    over the contact)."""
    rate = 0.5

    def make(le):
        a, shift = PLACES["y face" if le else "interior"]
        sim = hidem.Simulation(law="hertz", dt=2e-5, skin=0.015625, sort_every=0,
                               initial_overlap=0.2, periodic=(True, True, True),
                               box=((0, 0, 0), (1, 1, 1)))
        sim.add_material(MAT)
        b = a + D + (shift if le else 0.0)
        vb = VB - np.array([rate, 0, 0]) if le else VB
        sim.add_particles(np.array([a, b]), np.array([R, R]), velocities=np.array([VA, vb]),
                          angular_velocities=np.array([WA, WB]))
        sim.shear_rate = rate if le else 0.0
        return sim

    ref, sim = make(False), make(True)
    for s in (ref, sim):
        s.run(steps=0, progress=False)
    np.testing.assert_array_equal(sim.forces, ref.forces)
    for s in (ref, sim):
        s.run(steps=150, progress=False)
    assert sim.counts()["pair_contacts"] == 1
    np.testing.assert_allclose(sim.forces, ref.forces, rtol=1e-9)
    d = sim.positions[1] - sim.positions[0] + np.array([sim.shear_offset, 1.0, 0.0])
    np.testing.assert_allclose(d, ref.positions[1] - ref.positions[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.shear_offset, rate * 1.0 * sim.time, rtol=1e-12)


def test_lees_edwards_restart_continues_bit_for_bit(tmp_path):
    sim = sheared_gas(n=150)
    sim.run(duration=0.02, progress=False)
    path = tmp_path / "le.ckpt"
    sim.checkpoint(path)
    sim.run(duration=0.02, progress=False)
    back = hidem.Simulation.restart(path)
    assert back.shear_rate == 10.0
    back.run(duration=0.02, progress=False)
    for name in ("positions", "velocities", "angular_velocities", "images"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sim, name))
    assert back.shear_offset == sim.shear_offset


def test_lees_edwards_python_and_program_agree_bit_for_bit(tmp_path):
    sim = sheared_gas(n=150)
    nml = write_program_input(sim, tmp_path, steps=1500)
    assert "shear_rate = 10.0" in nml.read_text()
    sim.run(steps=1500, progress=False)
    assert sim.counts()["rebuilds"] > 5
    snap = read_snapshot(run_program(nml, timeout=120).final)
    np.testing.assert_array_equal(snap["position"], sim.positions)
    np.testing.assert_array_equal(snap["velocity"], sim.velocities)


def test_hdf5_copy_of_a_periodic_checkpoint_round_trips(tmp_path):
    sim = sheared_gas(n=100)
    sim.run(duration=0.01, progress=False)
    path = tmp_path / "a.ckpt"
    sim.checkpoint(path)
    ckpt.to_hdf5(path, tmp_path / "a.h5")
    ckpt.from_hdf5(tmp_path / "a.h5", tmp_path / "b.ckpt")
    assert (tmp_path / "b.ckpt").read_bytes() == path.read_bytes()


def test_a_prescribed_plate_slides_through_the_periodic_face():
    """A rough plate of prescribed spheres sliding along x through the periodic x face
    drags a frictional layer resting on it (gravity -y): the plate keeps its velocity
    and its spacing as it wraps, and every sphere of the layer, periodic as it is, moves
    alike whether its contacts cross the face or not."""
    L = 0.08
    sim = hidem.Simulation(dt=1e-5, skin=0.0005, gravity=(0, -9.81, 0),
                           periodic=(True, False, True), box=((0, -1, 0), (L, 1, L)))
    sim.add_material(hidem.Material(young=1e7, restitution=0.5, friction=0.5, kn=2e3))
    g = np.arange(8) * 0.01 + 0.005
    px, pz = np.meshgrid(g, g)
    plate = np.column_stack([px.ravel(), np.zeros(64), pz.ravel()])
    vplate = np.array([0.5, 0.0, 0.0])
    sim.add_particles(plate, 0.005, velocities=np.tile(vplate, (64, 1)), fixed=True)
    layer = plate + np.array([0.0025, 0.0098, 0.0025])
    sim.add_particles(layer, 0.004)
    sim.run(duration=0.2, progress=False)      # the plate crosses the box once and more
    pos, vel = sim.positions, sim.velocities
    assert np.all(vel[:64] == vplate)
    assert np.all(sim.images[:64, 0] >= 1)
    d = np.sort(pos[:64, 0].reshape(8, 8), axis=1)
    gaps = np.diff(np.concatenate([d, d[:, :1] + L], axis=1), axis=1)
    np.testing.assert_allclose(gaps, 0.01, rtol=0, atol=1e-12)
    # dragged (the tangential springs make it overshoot the plate's speed at first)
    assert vel[64:, 0].mean() > 0.1
    # every sphere of the layer sits alike on the periodic plate: the same motion to
    # round-off, those that crossed the face (or sit across it) included
    assert np.ptp(vel[64:], axis=0).max() < 1e-9
    assert np.ptp(pos[64:, 1]) < 1e-9 and np.all(pos[64:, 1] > 0.004)


def test_lees_edwards_divided_on_two_threads_follows_the_undivided_run(dem):
    """8 regions on 2 threads under shear: the images of the sliding faces are in the
    regions' halos as the other images are; positions to round-off (1e-12 m over 1500
    steps, 40 rebuilds), the same cards."""
    ref = sheared_gas(n=300, seed=3)
    sim = sheared_gas(n=300, seed=3)
    sim.regions = (2, 2, 2)
    sim.threads = 2
    for s in (ref, sim):
        s.run(steps=1500, progress=False)
    assert sim.counts()["regions"] == 8 and ref.counts()["rebuilds"] > 30
    np.testing.assert_allclose(sim.positions, ref.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.velocities, ref.velocities, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(dem.sorted_cards(sim)[0], dem.sorted_cards(ref)[0])
    assert sim.shear_offset == ref.shear_offset
