"""Motion: the integrator, the energy ledger, and the tangential and rolling contact laws
against closed-form rigid-body results.

Sources: velocity Verlet (Swope et al. 1982, J. Chem. Phys. 76:637; Hairer, Lubich &
Wanner 2003, Acta Numerica 12:399 for its bounded energy error); a sphere sliding on a
plane (e.g. Goldstein, Classical Mechanics; Kharaz et al. 2001 use it to validate DEM
friction); rolling resistance of the EPSD2 kind (Iwashita & Oda 1998; Ai et al. 2011,
Powder Technol. 206:269, whose model the limit torque mu_r R* fn comes from).
"""

import math

import numpy as np
import pytest

import hidem

G = 9.81


def _total(en):
    return en["kinetic"] + en["rotational"] + en["elastic"] + en["potential"]


# ---------------------------------------------------------------------------------------
# free fall
# ---------------------------------------------------------------------------------------

def test_free_fall_is_exact():
    """A lone sphere under constant gravity: velocity Verlet integrates a constant force
    exactly, x_n = x0 + v0 t_n + g t_n^2 / 2 and v_n = v0 + g t_n with t_n = n dt, so the
    only error is round-off (~n eps |x| = 2000 * 1e-16, asserted at 1e-9 relative)."""
    g = np.array([0.3, -0.2, -G])
    x0 = np.array([0.1, -0.2, 0.3])
    v0 = np.array([1.0, 2.0, 3.0])
    sim = hidem.Simulation(law="hertz", dt=1.0, gravity=g)
    sim.add_material(hidem.SAND)
    sim.add_particles([x0], 0.01, velocities=[v0])
    sim.dt = 0.2 * sim.critical_dt
    dt = sim.dt
    rows = []
    sim.attach(lambda s: rows.append((s.step, s.time, *s.positions[0], *s.velocities[0])),
               every=50)
    sim.run(steps=2000, progress=False)
    a = np.array(rows)
    n, t = a[:, 0], a[:, 1]
    assert np.allclose(t, n * dt, rtol=1e-12, atol=0)
    tn = n * dt
    x_th = x0 + v0 * tn[:, None] + 0.5 * g * tn[:, None] ** 2
    v_th = v0 + g * tn[:, None]
    scale_x = np.abs(x_th).max()
    scale_v = np.abs(v_th).max()
    assert np.abs(a[:, 2:5] - x_th).max() <= 1e-9 * scale_x
    assert np.abs(a[:, 5:8] - v_th).max() <= 1e-9 * scale_v
    # no contacts: no force, and the ledger holds kinetic <-> potential exactly
    assert np.all(sim.forces == 0.0)
    en = sim.energies()
    assert abs(en["closure_error"]) <= 1e-9 * en["kinetic"]


# ---------------------------------------------------------------------------------------
# fused kicks: a run of n steps is n runs of one step, bit for bit
# ---------------------------------------------------------------------------------------

def _fused_scene(rng, central):
    """Frictional, damped spheres with rolling friction, a pusher with prescribed motion
    (its work on the others is booked), and either a box with a moving lid and a turning
    floor under gravity, or central gravity and no walls."""
    mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=0.5,
                         friction=0.5, rolling_friction=0.05)
    sim = hidem.Simulation(law="hertz", dt=1.0,
                           gravity=(0.0, 0.0, 0.0 if central else -G))
    sim.add_material(mat)
    side = 0.014
    pos, r = hidem.packing.random_box(80, ("uniform", 0.8e-3, 1.5e-3), (0, 0, 0),
                                      (side, side, side), rng=rng)
    fixed = np.zeros(80, dtype=bool)
    fixed[0] = True                                  # the pusher: moves at its velocity
    sim.add_particles(pos, r, velocities=rng.normal(0.0, 1.0, (80, 3)),
                      angular_velocities=rng.normal(0.0, 50.0, (80, 3)), fixed=fixed)
    if central:
        sim.set_central_gravity(center=(side / 2, side / 2, side / 2), mu=2e-4)
    else:
        sim.add_walls(hidem.box((0, 0, 0), (side, side, side)))
        sim.set_wall_motion(5, velocity=(0.0, 0.0, -0.05))
        sim.set_wall_motion(0, angular_velocity=(0.0, 0.0, 20.0),
                            center=(side / 2, side / 2, 0))
    sim.dt = 0.1 * sim.critical_dt
    return sim


@pytest.mark.parametrize("central", [False, True])
def test_fused_kicks_give_the_same_numbers_however_a_run_is_chunked(central):
    """Within a run each step's second half kick shares its pass over the particles with
    the next step's first half kick (hidem_integrator's second_half_kick with next); the
    last step of a run ends with the second half kick alone. Both do the same floating-point
    operations in the same order (hidem_integrator_loops.f90, compiled without fused
    multiply-adds), so 1500 steps in one run, in 1500 runs of one step (no fused pass at
    all) and in uneven chunks must end in identical states and energy ledgers: asserted
    exactly (==), with rotation, rolling friction, a prescribed particle, moving walls and
    central gravity. Checked that it fails when the loops are compiled with fused
    multiply-adds (the states then differ by some 1e-19 m, and with the central
    acceleration computed in the LTO'd core even without the fused pass)."""
    runs = {"one run": [1500], "single steps": [1] * 1500, "chunks": [1, 2, 497, 1000]}
    out = {}
    for name, chunks in runs.items():
        sim = _fused_scene(np.random.default_rng(7), central)
        for c in chunks:
            sim.run(steps=c, progress=False)
        assert sim.step == 1500
        out[name] = (sim.positions, sim.velocities, sim.angular_velocities, sim.forces,
                     sim.torques, sim.energies(), sim.counts())
    ref = out["one run"]
    print(f"\n[fused kicks, central={central}] pair contacts {ref[6]['pair_contacts']}, "
          f"wall contacts {ref[6]['wall_contacts']}, boundary work "
          f"{ref[5]['boundary_work']:.3e} J, rebuilds {ref[6]['rebuilds']}")
    assert ref[6]["pair_contacts"] > 0
    assert central or ref[5]["boundary_work"] != 0.0
    for name in ("single steps", "chunks"):
        got = out[name]
        for a, b in zip(ref[:5], got[:5]):
            assert np.array_equal(a, b), name
        assert got[5] == ref[5], name
        assert got[6] == ref[6], name


def test_advancing_zero_steps_changes_nothing():
    """The core's advance by 0 steps (hd_advance, which run() never calls with 0) leaves
    the state as it is: the first half kick of a run belongs to its first step. (Before
    the fix it kicked and drifted the particles without counting a step.)"""
    from hidem import _core
    from hidem.simulation import call_core
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -G))
    sim.add_material(hidem.SAND)
    sim.add_particles([(0.0, 0.0, 0.1)], 0.01, velocities=[(1.0, 0.0, 0.0)])
    sim.run(steps=3, progress=False)
    x, v = sim.positions, sim.velocities
    call_core(_core.hd_advance, sim.handle, 0)
    assert sim.step == 3
    np.testing.assert_array_equal(sim.positions, x)
    np.testing.assert_array_equal(sim.velocities, v)


# ---------------------------------------------------------------------------------------
# energy conservation and the ledger
# ---------------------------------------------------------------------------------------

def _classic_step(mat, rmin, law):
    """The classic critical-step estimates the tests were sized with: the Rayleigh time
    pi r sqrt(rho/G) / (0.1631 nu + 0.8766) (Hertz) or sqrt(m/k) with k the larger of kn
    and 3.5 kt (linear), for the smallest sphere."""
    if law == "hertz":
        g = mat.young / (2 * (1 + mat.poisson))
        return math.pi * rmin * math.sqrt(mat.density / g) / (0.1631 * mat.poisson + 0.8766)
    m = 4 / 3 * math.pi * rmin ** 3 * mat.density
    return math.sqrt(m / max(mat.kn, 3.5 * mat.kt_ratio * mat.kn))


def _box_scene(rng, law, e, mu, mur=0.0, n=80, dt_fraction=0.02, speed=0.3):
    """n spheres (r 0.8-1.5 mm) at random in a 20 mm box of rigid planes, gravity on,
    random velocities; dt = dt_fraction of the classic estimate (_classic_step), which is
    below hidem's critical-step estimate for these fractions."""
    mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=e,
                         friction=mu, rolling_friction=mur, kn=2e3)
    sim = hidem.Simulation(law=law, dt=1.0, gravity=(0.0, 0.0, -G))
    k = sim.add_material(mat)
    side = 0.02
    sim.add_walls(hidem.box((0, 0, 0), (side, side, side)))
    pos, r = hidem.packing.random_box(n, ("uniform", 0.8e-3, 1.5e-3), (0, 0, 0),
                                      (side, side, side), rng=rng)
    sim.add_particles(pos, r, material=k, velocities=rng.normal(0.0, speed, (n, 3)))
    sim.dt = dt_fraction * _classic_step(mat, r.min(), law)
    assert sim.dt < sim.critical_dt
    return sim


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_energy_conserved_without_dissipation(rng, law):
    """e = 1, mu = 0, spheres bouncing off each other and the walls under gravity.

    Velocity Verlet is symplectic: its energy error does not drift but oscillates with a
    relative amplitude of order (omega dt)^2 / 8 of the energy held in contacts, with
    omega = pi / t_c <= pi / t_R. At dt = 0.02 t_R that is < 5e-4 of the contact energy
    (itself a small part of the total), so the bound 1e-3 on the relative deviation of
    the total energy from its start value is loose (measured: ~1e-7)."""
    sim = _box_scene(rng, law, e=1.0, mu=0.0)
    e0 = sim.energies()
    rows = []

    def obs(s):
        c = s.counts()
        rows.append((_total(s.energies()), c["pair_contacts"] + c["wall_contacts"]))

    sim.attach(obs, every=100)
    sim.run(steps=20000, progress=False)
    a = np.array(rows)
    ref = _total(e0)
    drift = np.abs(a[:, 0] - ref).max() / ref
    print(f"\n[energy, {law}] max relative deviation {drift:.2e}, "
          f"contacts seen {int(a[:, 1].sum())}, rebuilds {sim.counts()['rebuilds']}")
    assert a[:, 1].sum() > 20, "too few contacts for the test to mean anything"
    assert drift < 1e-3
    en = sim.energies()
    assert en["damping"] == 0.0 and en["friction"] == 0.0
    assert abs(en["closure_error"]) < 1e-3 * ref


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_ledger_closes_in_a_damped_frictional_run(rng, law):
    """e = 0.5, mu = 0.5, mu_r = 0.05, gravity, a lid moving down and a floor turning
    about its normal (boundary work), and a velocity kick between chunks (external work).

    The closure error is what the books do not explain. Each booking is exact up to a
    first-order term in dt / t_c: the dashpot's work is booked with the half-step
    velocity and the Hertz-Mindlin spring stiffness of the step before with the overlap
    estimated as delta + vn dt. With dt = 0.02 t_R and t_c of several t_R that is below
    1 % of what is booked; the bound is 2 % of the dissipated energy (measured: 0.2 %). Before the fix of the tangential and rolling ledger
    (hidem_contact_tangential / _rolling) it was 20 % (Hertz) and 2.8 % (linear) here."""
    sim = _box_scene(rng, law, e=0.5, mu=0.5, mur=0.05)
    side = 0.02
    sim.set_wall_motion(5, velocity=(0.0, 0.0, -0.05))       # the lid (+z face)
    sim.set_wall_motion(0, angular_velocity=(0.0, 0.0, 20.0), center=(side / 2, side / 2, 0))
    sim.run(steps=10000, progress=False)
    sim.velocities = 1.5 * sim.velocities                    # external work
    sim.run(steps=10000, progress=False)
    en = sim.energies()
    dissipated = en["damping"] + en["friction"]
    print(f"\n[ledger, {law}] closure / dissipated = {en['closure_error'] / dissipated:.2e} "
          f"(damping {en['damping']:.3e}, friction {en['friction']:.3e}, boundary "
          f"{en['boundary_work']:.3e}, external {en['external_work']:.3e} J)")
    assert en["damping"] > 0.05 * en["reference"]
    assert en["friction"] > 0.05 * en["reference"]
    assert en["boundary_work"] != 0.0 and en["external_work"] > 0.0
    assert abs(en["closure_error"]) < 0.02 * dissipated


# ---------------------------------------------------------------------------------------
# sliding to rolling
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_sliding_sphere_reaches_rolling(dem, law):
    """A sphere launched at v0 without spin on a plane with friction mu: the friction
    force mu m g decelerates it, dv/dt = -mu g, while its torque spins it up,
    R dw/dt = (5/2) mu g; pure rolling v = w R is reached at t = 2 v0 / (7 mu g) with
    v = 5/7 v0. Asserted: the time the slip v - w R crosses zero within 2 %, the speed
    then and at the end (after twice that time) within 1 %."""
    mu, v0, R = 0.3, 1.0, 0.005
    mat = hidem.Material(young=1e8, poisson=0.25, density=2500.0, restitution=0.5,
                         friction=mu, kn=1e4)
    sim, _ = dem.sphere_on_plane(law, mat, R, G, velocity=(v0, 0, 0), dt_fraction=0.1)
    t_roll = 2 * v0 / (7 * mu * G)
    rec = dem.Recorder(sim, lambda s: (s.time, s.velocities[0, 0],
                                       s.angular_velocities[0, 1] * R), every=5)
    sim.run(duration=2 * t_roll, progress=False)
    t, v, wr = rec.array().T
    slip = v - wr
    i = int(np.argmax(slip <= 0))
    assert i > 0, "the sphere never stopped sliding"
    ts = t[i - 1] + slip[i - 1] * (t[i] - t[i - 1]) / (slip[i - 1] - slip[i])
    vs = np.interp(ts, t, v)
    print(f"\n[slide->roll, {law}] t err {abs(ts / t_roll - 1):.2e}, v err "
          f"{abs(vs / (5 / 7 * v0) - 1):.2e}, final v err {abs(v[-1] / (5 / 7 * v0) - 1):.2e}")
    assert ts == pytest.approx(t_roll, rel=0.02)
    assert vs == pytest.approx(5 / 7 * v0, rel=0.01)
    assert v[-1] == pytest.approx(5 / 7 * v0, rel=0.01)
    # while sliding the deceleration is mu g (a straight line: fit the first 80 %)
    sel = t < 0.8 * ts
    slope = np.polyfit(t[sel], v[sel], 1)[0]
    assert slope == pytest.approx(-mu * G, rel=0.01)


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_rolling_resistance(dem, law):
    """A sphere rolling without slip (v = w R) on a plane. With rolling friction mu_r the
    EPSD2 torque saturates at mu_r R fn = mu_r R m g; with m a = F and
    I dw/dt = -F R - mu_r R m g, a = w' R gives a = -(5/7) mu_r g (asserted within 2 %,
    from a line fit over the middle of the run). Without it the sphere keeps rolling at
    v0 (asserted to 1e-6: nothing but round-off acts)."""
    mur, v0, R = 0.05, 0.5, 0.005
    decel = 5 / 7 * mur * G
    duration = 0.5 * v0 / decel
    speeds = {}
    for m_r in (mur, 0.0):
        mat = hidem.Material(young=1e8, poisson=0.25, density=2500.0, restitution=0.5,
                             friction=0.5, rolling_friction=m_r, kn=1e4)
        sim, d = dem.sphere_on_plane(law, mat, R, G, velocity=(v0, 0, 0), dt_fraction=0.2)
        # no slip at the contact point, at R - d below the centre
        sim.angular_velocities = [[0.0, v0 / (R - d), 0.0]]
        rec = dem.Recorder(sim, lambda s: (s.time, s.velocities[0, 0]), every=20)
        sim.run(duration=duration, progress=False)
        speeds[m_r] = rec.array()
    t, v = speeds[mur].T
    sel = (t > 0.2 * duration) & (t < 0.8 * duration)
    slope = np.polyfit(t[sel], v[sel], 1)[0]
    print(f"\n[rolling resistance, {law}] deceleration err {abs(-slope / decel - 1):.2e}, "
          f"free rolling speed change {np.abs(speeds[0.0][:, 1] / v0 - 1).max():.1e}")
    assert -slope == pytest.approx(decel, rel=0.02)
    assert v[-1] == pytest.approx(v0 - decel * duration, rel=0.02)
    assert np.abs(speeds[0.0][:, 1] / v0 - 1).max() < 1e-6


def test_rotation_off_keeps_a_frictional_sphere_sliding(dem):
    """rotation=False: a sphere launched along a frictional plane never spins, so it
    slides with dv/dt = -mu g until it stops, at t = v0 / (mu g) after covering
    v0^2 / (2 mu g) (Coulomb; the friction force stays at mu m g while it slides)."""
    mu, v0, R = 0.4, 0.3, 0.01
    mat = hidem.Material(young=1e7, poisson=0.3, density=2500.0, restitution=0.5,
                         friction=mu)
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -G), rotation=False)
    sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    m = 4 / 3 * math.pi * R ** 3 * mat.density
    # resting overlap of Hertz under its weight: m g = 4/3 E* sqrt(R) d^(3/2)
    estar = mat.young / (1 - mat.poisson ** 2)
    d = (m * G / (4 / 3 * estar * math.sqrt(R))) ** (2 / 3)
    sim.add_particles([[0.0, 0.0, R - d]], R, velocities=[[v0, 0.0, 0.0]])
    sim.set_guard(initial_overlap=0.1)
    t_stop = v0 / (mu * G)
    sim.run(duration=0.5 * t_stop, progress=False)
    v = sim.velocities[0, 0]
    assert np.all(sim.angular_velocities == 0.0)
    assert v == pytest.approx(v0 - mu * G * sim.time, rel=1e-3)
    sim.run(duration=0.7 * t_stop, progress=False)
    assert abs(sim.velocities[0, 0]) < 0.01 * v0
    assert sim.positions[0, 0] == pytest.approx(v0 ** 2 / (2 * mu * G), rel=0.01)
