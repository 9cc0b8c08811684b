"""The time integration schemes (issue 18): velocity Verlet (the default) and symplectic
Euler, chosen per Simulation (``integrator=``), in the core (hidem_integrator.f90, the
loops in hidem_integrator_loops.f90), the program's ``&run integrator`` and checkpoints.

What is held:
* free fall, where both schemes have a closed form: Verlet exact, symplectic Euler
  x_n = x_0 + v_0 t + g t^2/2 + g t dt/2 (first order) with exact velocities;
* the order of convergence on a bouncing sphere against a dt/64 run of the same scheme;
* the stability threshold of each scheme on an undamped contact (omega dt = 2 for both:
  the schemes share the position recurrence, docs/integrators.md), and so the same
  ``critical_dt``;
* a run of n steps equals n runs of one step, bit for bit; Python and the program agree
  bit for bit; a checkpoint carries the scheme and the restart continues bit for bit;
* bad names and ids are refused with nothing changed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import hidem
from hidem import HidemError, _core
from hidem.errors import call_core
from hidem.io.program import read_snapshot, run_program, write_program_input

SCHEMES = ("verlet", "symplectic_euler")
G = 9.81
SOFT = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=0.6,
                      friction=0.4, kn=2e3)


def lone_sphere(integrator, dt, z0=1.0, vz0=0.3, law="linear", mat=SOFT):
    """One sphere (r = 1 cm) in free space under gravity -g z."""
    sim = hidem.Simulation(law=law, dt=dt, gravity=(0.0, 0.0, -G), integrator=integrator)
    m = sim.add_material(mat)
    sim.add_particles([[0.0, 0.0, z0]], 0.01, material=m, velocities=[[0.1, 0.0, vz0]])
    return sim


def box_scene(integrator, law="hertz", n=216, seed=3):
    """~200 frictional spheres with random velocities and spins in a box whose lid moves
    down (walls, friction, rotation: every loop of the integrator is used)."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law=law, gravity=(0.0, 0.0, -9.81), integrator=integrator)
    m = sim.add_material(SOFT)
    walls = hidem.walls.box((0, 0, 0), (0.08, 0.08, 0.12))
    walls[-1].motion.velocity[:] = (0.0, 0.0, -0.5)   # the lid (+z face)
    sim.add_walls(walls)
    r = 0.004
    pos, rad = hidem.packing.lattice(n, r, origin=(0.01, 0.01, 0.01), spacing=2.2 * r)
    rad = rad * rng.uniform(0.9, 1.0, n)
    sim.add_particles(pos, rad, material=m, velocities=rng.normal(0.0, 0.3, (n, 3)),
                      angular_velocities=rng.normal(0.0, 20.0, (n, 3)))
    return sim


def state(sim):
    s = sim.snapshot()
    return {k: s[k].copy() for k in ("position", "velocity", "angular_velocity")}


def assert_same(a, b, what):
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{what}: {k} differs by {np.max(np.abs(a[k] - b[k]))}"


# ---- closed forms ---------------------------------------------------------------------

@pytest.mark.parametrize("integrator", SCHEMES)
def test_free_fall_closed_form(integrator):
    """Constant acceleration: Verlet is exact; symplectic Euler (v += dt a, then
    x += dt v) gives x_n = x_0 + v_0 t - g dt^2 n (n + 1) / 2, i.e. the exact path plus
    -g t dt / 2, and exact velocities. Tolerance: round-off of 400 additions of numbers
    of order 1 m (1e-12 m), far below the first-order term g t dt / 2 = 2e-4 m."""
    dt, n = 1.0e-4, 400
    sim = lone_sphere(integrator, dt)
    sim.run(steps=n, progress=False)
    t = n * dt
    s = sim.snapshot()
    z, vz = s["position"][0, 2], s["velocity"][0, 2]
    exact = 1.0 + 0.3 * t - 0.5 * G * t * t
    offset = -0.5 * G * t * dt if integrator == "symplectic_euler" else 0.0
    assert abs(z - (exact + offset)) < 1e-12, (z, exact, offset)
    assert abs(vz - (0.3 - G * t)) < 1e-12
    assert abs(s["position"][0, 0] - 0.1 * t) < 1e-12    # no force along x: exact
    assert sim.integrator == integrator


# ---- order of convergence -------------------------------------------------------------

def _bounce(integrator, dt, law):
    """A sphere dropped 2 mm onto a plane (no damping, e = 1), observed after one bounce
    at t = 0.05 s: height [m] and vertical velocity [m/s]."""
    mat = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=1.0,
                         friction=0.0, kn=2e3)
    sim = hidem.Simulation(law=law, dt=dt, gravity=(0.0, 0.0, -G), integrator=integrator)
    m = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1), material=m))
    sim.add_particles([[0.0, 0.0, 0.012]], 0.01, material=m)
    sim.run(steps=int(round(0.05 / dt)), progress=False)
    s = sim.snapshot()
    return s["position"][0, 2], s["velocity"][0, 2]


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_order_of_convergence(law):
    """Height error after the bounce against a dt/64 run of the same scheme, at dt, dt/2,
    dt/4 (dt = 1e-5 s, about 1/300 of the contact duration): the fitted slope of log
    error against log dt is the scheme's order, 1 for symplectic Euler, 2 for Verlet.
    (Symplectic Euler's velocities are second order here: in free flight they are exact,
    test_free_fall_closed_form; its positions carry the first-order term.) The contact
    start falls at different points of a step at each dt, so the slopes scatter (measured
    1.07 and 2.0 to 2.6): the bounds are 0.8..1.3 and >= 1.6, the orders being 1 apart;
    the reference's own error shifts a first-order slope by +0.04 (err ~ dt - dt/64)."""
    base = 1.0e-5
    slopes = {}
    for integrator in SCHEMES:
        ref = _bounce(integrator, base / 64, law)
        dts = [base, base / 2, base / 4]
        err = [abs(_bounce(integrator, dt, law)[0] - ref[0]) for dt in dts]
        slopes[integrator] = np.polyfit(np.log(dts), np.log(err), 1)[0]
    print("fitted orders:", slopes)
    assert 0.8 <= slopes["symplectic_euler"] <= 1.3, slopes
    assert slopes["verlet"] >= 1.6, slopes


# ---- stability ------------------------------------------------------------------------

def _oscillator_grows(integrator, factor):
    """A sphere resting on a plane by an undamped linear spring under 100 g, started 1 %
    of the static overlap away from rest, stepped at dt = factor * 2 / omega,
    omega = sqrt(kn / m). True when it diverged (the guards stop it, or the amplitude
    grew a hundredfold)."""
    mat = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=1.0,
                         friction=0.0, kn=2e3)
    r, g = 0.01, 100 * G
    mass = 4.0 / 3.0 * math.pi * r ** 3 * 2500.0
    omega = math.sqrt(2e3 / mass)
    static = mass * g / 2e3
    sim = hidem.Simulation(law="linear", dt=factor * 2.0 / omega, gravity=(0, 0, -g),
                           integrator=integrator, check_dt=False, max_overlap=0.9,
                           initial_overlap=0.9)
    m = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1), material=m))
    sim.add_particles([[0.0, 0.0, r - 1.01 * static]], r, material=m)
    try:
        sim.run(steps=300, progress=False)
    except hidem.HidemInstabilityError:
        return True
    amp = abs(sim.snapshot()["position"][0, 2] - (r - static))
    return amp > 100 * 0.01 * static


@pytest.mark.parametrize("integrator", SCHEMES)
def test_stability_threshold_is_omega_dt_2(integrator):
    """Both schemes integrate x'' = -omega^2 x stably for omega dt < 2 and not above
    (their common position recurrence; docs/integrators.md), and so they share the
    critical step estimate."""
    assert not _oscillator_grows(integrator, 0.97)
    assert _oscillator_grows(integrator, 1.03)


def test_critical_dt_is_the_same():
    a, b = box_scene("verlet"), box_scene("symplectic_euler")
    assert a.critical_dt == b.critical_dt


# ---- bit for bit ----------------------------------------------------------------------

def test_chunking_does_not_change_the_bits():
    """Symplectic Euler fuses a step's end with the next step's kick as Verlet does: one
    run of 300 steps equals 300 runs of one step and runs of uneven chunks."""
    a, b, c = (box_scene("symplectic_euler") for _ in range(3))
    a.run(steps=300, progress=False)
    for _ in range(300):
        b.run(steps=1, progress=False)
    for k in (7, 93, 200):
        c.run(steps=k, progress=False)
    assert_same(state(a), state(b), "300 x 1 step")
    assert_same(state(a), state(c), "chunks 7 + 93 + 200")
    assert a.energies() == b.energies()


def test_the_schemes_differ_and_both_close_the_ledger():
    """The same scene under the two schemes: different trajectories (first against second
    order), both with a ledger that closes to the scheme's error: measured 4.7e-4 (Euler)
    and 4.3e-4 (Verlet) of the energy at the start; the bound 2e-3 leaves a factor 4."""
    runs = {}
    for integrator in SCHEMES:
        sim = box_scene(integrator)
        sim.run(steps=1500, progress=False)
        runs[integrator] = (state(sim), sim.energies())
    d = np.max(np.abs(runs["verlet"][0]["position"] - runs["symplectic_euler"][0]["position"]))
    assert d > 1e-9
    for integrator, (_, e) in runs.items():
        assert abs(e["closure_error"]) < 2e-3 * e["reference"], (integrator, e)


def test_program_cross_validation_symplectic_euler(tmp_path):
    """Python and hidem-run with &run integrator = 'symplectic_euler': the same bits."""
    sim = box_scene("symplectic_euler")
    nml = write_program_input(sim, tmp_path, steps=800)
    assert "symplectic_euler" in nml.read_text()
    sim.run(steps=800, progress=False)
    snap = read_snapshot(run_program(nml, timeout=120).final)
    s = sim.snapshot()
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(s[k], snap[k]), k
    assert snap["step"] == sim.step
    # and the scheme made a difference: Verlet's program run is elsewhere
    ver = box_scene("verlet")
    nml = write_program_input(ver, tmp_path / "v", steps=800)
    snapv = read_snapshot(run_program(nml, timeout=120).final)
    assert not np.array_equal(snapv["position"], snap["position"])


def test_checkpoint_carries_the_scheme(tmp_path):
    """Checkpoint at step 400 of 800 (flags bits 15-16): the restart is symplectic Euler
    and continues bit for bit, in Python and in the program."""
    ref = box_scene("symplectic_euler")
    ref.run(steps=800, progress=False)
    half = box_scene("symplectic_euler")
    half.run(steps=400, progress=False)
    ck = tmp_path / "half.ck"
    half.checkpoint(ck)
    with hidem.Simulation.restart(ck) as sim:
        assert sim.integrator == "symplectic_euler"
        assert call_core(_core.hd_get_integrator, sim.handle) == 1
        sim.run(steps=400, progress=False)
        assert_same(state(sim), state(ref), "Python restart")
    import hidem.checkpoint as hc
    nml = hc.write_restart_input(ck, tmp_path / "p", 400, prefix="snap")
    snap = read_snapshot(run_program(nml, timeout=120).final)
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(snap[k], state(ref)[k]), f"program restart: {k}"


def test_verlet_checkpoint_restarts_as_verlet(tmp_path):
    sim = box_scene("verlet")
    sim.run(steps=10, progress=False)
    sim.checkpoint(tmp_path / "v.ck")
    with hidem.Simulation.restart(tmp_path / "v.ck") as back:
        assert back.integrator == "verlet"


def test_switching_between_runs():
    """A scheme may change between runs: Verlet for 200 steps then symplectic Euler for
    200 equals a symplectic Euler run started from Verlet's state at step 200."""
    a = box_scene("verlet")
    a.run(steps=200, progress=False)
    a.integrator = "symplectic_euler"
    a.run(steps=200, progress=False)
    b = box_scene("verlet")
    b.run(steps=200, progress=False)
    b.integrator = "symplectic_euler"
    for _ in range(4):
        b.run(steps=50, progress=False)
    assert_same(state(a), state(b), "switched")


# ---- bad input ------------------------------------------------------------------------

def test_bad_integrator_is_refused():
    with pytest.raises(ValueError, match="integrator = 'gear4' is unknown.*symplectic_euler"):
        hidem.Simulation(integrator="gear4")
    with pytest.raises(ValueError, match="integrator = 3"):
        hidem.Simulation(integrator=3)
    sim = box_scene("verlet")
    with pytest.raises(ValueError, match="'leapfrog'"):
        sim.integrator = "leapfrog"
    assert sim.integrator == "verlet"
    # the core refuses an unknown id and keeps its scheme
    with pytest.raises(HidemError, match="scheme id 2 is unknown"):
        call_core(_core.hd_set_integrator, sim.handle, 2)
    assert call_core(_core.hd_get_integrator, sim.handle) == 0


def test_program_refuses_a_bad_integrator(tmp_path):
    sim = lone_sphere("verlet", 1e-4)
    nml = write_program_input(sim, tmp_path, steps=1)
    text = nml.read_text().replace("'verlet'", "'gear'")
    nml.write_text(text)
    with pytest.raises(HidemError, match="integrator = 'gear' must be one of 'verlet', "
                                         "'symplectic_euler'"):
        run_program(nml, timeout=60)
