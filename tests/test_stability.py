"""Stability on stiff and extreme cases, and the critical-step estimate.

Every case either runs stably -- finite state, energy bounded (the ledger closes), total
momentum conserved where nothing outside acts -- or stops with a HidemError /
HidemInstabilityError whose message says what went wrong, at which step, for which
particles and what would fix it. Risky cases run in a subprocess (``isolated``) with a
timeout, so a crash or a hang fails the test instead of killing pytest.

The estimate (sim_critical_dt, docs/stability.md) is checked to be conservative: runs
at dt = critical_dt are stable on the stiffest persistent-contact scenes we know (a
compressed lattice: every sphere touching 12 neighbours, a dense random packing under
gravity, mixed materials, walls, rolling friction), and is shown not to be absurdly small:
the same scenes blow up a few times above it.

Tolerances: velocity Verlet conserves linear momentum to round-off (pair forces are
applied equal and opposite): |sum m v| <= 1e-12 sum m |v|. The ledger of a stable run
closes to O(dt^2) (a few 1e-3 of the energy scale at the critical step, measured); an
unstable integration creates energy at least of the order of the energy scale.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import hidem
from hidem import HidemInstabilityError

STEEL10 = hidem.Material(young=208e9, poisson=0.3, density=7850.0, restitution=0.9,
                         friction=0.3)
SOFT = hidem.Material(young=1e6, poisson=0.3, density=1000.0, restitution=0.5,
                      friction=0.5)


def isolated(code: str, timeout: float = 120.0) -> dict:
    """Run ``code`` (which must print one JSON object as its last line) in a fresh
    Python process; a crash or a hang fails the test with its output."""
    try:
        p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)],
                           capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the case hung (no result within {timeout} s)")
    if p.returncode != 0:
        pytest.fail(f"the case crashed the process (exit {p.returncode}):\n"
                    f"{p.stdout[-2000:]}\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


#: the subprocess prelude: run a simulation, report the outcome as JSON
PRELUDE = """
import json, math, numpy as np, hidem
def outcome(sim, steps, **extra):
    try:
        sim.run(steps=steps, progress=False)
        err = None
        kind = None
    except hidem.HidemError as e:
        err, kind = str(e), type(e).__name__
    e = sim.energies()
    st = sim.snapshot() if sim.n else None
    out = {"error": err, "kind": kind, "step": sim.step, "n": sim.n,
           "finite": bool(st is None or (np.isfinite(st["position"]).all()
                                         and np.isfinite(st["velocity"]).all())),
           "closure": e["closure_error"], "energies": e}
    if st is not None and err is None:
        m = sim.masses
        out["momentum"] = (m[:, None] * st["velocity"]).sum(0).tolist()
        out["momentum_scale"] = float((m * np.linalg.norm(st["velocity"], axis=1)).sum())
        out["max_speed"] = float(np.linalg.norm(st["velocity"], axis=1).max())
    out.update(extra)
    print(json.dumps(out))
"""


def _momentum(sim):
    m, v = sim.masses, sim.velocities
    return (m[:, None] * v).sum(0), float((m * np.linalg.norm(v, axis=1)).sum())


def _pair(law, mat, r1, r2, speed, dt="auto", gravity=(0, 0, 0)):
    """Spheres r1 (at x < 0) and r2 closing head-on at ``speed`` [m/s], 1e-3 r1 apart."""
    sim = hidem.Simulation(law=law, dt=dt, gravity=gravity)
    k = sim.add_material(mat)
    g = 1e-3 * r1
    m1, m2 = r1 ** 3, r2 ** 3
    v1, v2 = speed * m2 / (m1 + m2), -speed * m1 / (m1 + m2)   # zero total momentum
    sim.add_particles([[-r1 - g / 2, 0, 0], [r2 + g / 2, 0, 0]], [r1, r2], material=k,
                      velocities=[[v1, 0, 0], [v2, 0, 0]])
    return sim


def _rebound(sim, speed):
    v = sim.velocities
    return float(v[1, 0] - v[0, 0]) / speed


# ---------------------------------------------------------------------------------------
# stiff, soft, fast
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_stiff_steel_microspheres(law):
    """Steel, E = 208 GPa, r = 10 um, 1 m/s: the Rayleigh time is ~1e-8 s; dt="auto"
    resolves the contact, the restitution comes out as set (e = 0.9 within 1 %, the
    first-order dashpot error at dt = auto is ~0.1-1 %, docs/work_precision.md),
    momentum is conserved and the ledger closes."""
    mat = hidem.Material(young=208e9, poisson=0.3, density=7850.0, restitution=0.9,
                         friction=0.3, kn=1e5)
    sim = _pair(law, mat, 10e-6, 10e-6, 1.0)
    assert sim.critical_dt < 2e-8
    sim.run(steps=int(3e-7 / sim.dt), progress=False)
    assert _rebound(sim, 1.0) == pytest.approx(0.9, rel=0.01)
    p, scale = _momentum(sim)
    assert np.all(np.abs(p) <= 1e-12 * scale)
    ke0 = 0.5 * sim.masses[0] / 2 * 1.0
    assert abs(sim.energies()["closure_error"]) < 1e-2 * ke0


def test_soft_pile_is_stable_at_auto():
    """Very soft spheres (E = 1 MPa, r = 1 cm) stacked on a plane under gravity: static
    overlaps of ~1 % of the radius; dt="auto" keeps the stack at rest (it neither
    creeps nor jitters: kinetic energy < 1e-6 of the potential scale m g r after 0.3 s)
    and the ledger closes."""
    r = 0.01
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    k = sim.add_material(SOFT)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, r * (1 + 2 * i) * 1.0005] for i in range(5)], r, material=k)
    sim.run(duration=0.6, progress=False)
    m = sim.masses[0]
    e = sim.energies()
    assert e["kinetic"] < 1e-6 * 5 * m * 9.81 * r
    assert abs(e["closure_error"]) < 1e-3 * 5 * m * 9.81 * 10 * r
    z = sim.positions[:, 2]
    assert np.all(np.diff(z) > 1.9 * r)      # still a stack, overlaps a few % at most


def test_soft_fast_impact_stops_with_a_clear_message():
    """E = 1 MPa spheres meeting at 20 m/s overlap beyond half their radius whatever the
    step (Hertz: delta_max = 0.9 r): the guard stops the run naming the step, the pair
    and what to change, never a silent NaN."""
    out = isolated(PRELUDE + """
mat = hidem.Material(young=1e6, poisson=0.3, density=1000.0, restitution=0.5, friction=0.5)
sim = hidem.Simulation(law="hertz", dt="auto")
k = sim.add_material(mat)
sim.add_particles([[-0.0100005, 0, 0], [0.0100005, 0, 0]], 0.01, material=k,
                  velocities=[[10, 0, 0], [-10, 0, 0]], ids=[3, 4])
outcome(sim, 100000)
""")
    assert out["kind"] == "HidemInstabilityError"
    msg = out["error"]
    assert "overlap at step" in msg and "particles 3 and 4" in msg
    assert "reduce dt" in msg and "stiffness" in msg
    assert out["finite"]


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_high_speed_impact_at_auto(law):
    """Steel microspheres (r = 10 um) at 100 m/s: a step of the old Rayleigh estimate
    (1e-8 s) moves them 1 um = 0.1 r, and the Hertz contact lasts only ~2.4 Rayleigh
    times. The estimate now includes the impact (docs/stability.md), so dt="auto"
    resolves the contact: the run is stable, the restitution within 2 % of 0.9 and
    momentum conserved."""
    out = isolated(PRELUDE + f"""
mat = hidem.Material(young=208e9, poisson=0.3, density=7850.0, restitution=0.9,
                     friction=0.3, kn=5e5)
sim = hidem.Simulation(law="{law}", dt="auto")
k = sim.add_material(mat)
sim.add_particles([[-10.005e-6, 0, 0], [10.005e-6, 0, 0]], 10e-6, material=k,
                  velocities=[[50, 0, 0], [-50, 0, 0]])
steps = int(3e-7 / sim.dt)
outcome(sim, steps, e=None)
""")
    assert out["error"] is None and out["finite"]
    assert np.all(np.abs(out["momentum"]) <= 1e-12 * out["momentum_scale"])
    # the rebound speed: both spheres at +-45 m/s for e = 0.9
    assert out["max_speed"] == pytest.approx(45.0, rel=0.02)


def test_high_speed_impact_with_a_too_large_step_is_stopped():
    """The same 100 m/s impact at the old estimate's step (3 Rayleigh times, check_dt
    off): one step carries the spheres deep into each other. The run stops with an
    instability error naming the step and the pair, and asks for a smaller dt."""
    out = isolated(PRELUDE + """
mat = hidem.Material(young=208e9, poisson=0.3, density=7850.0, restitution=0.9, friction=0.3)
sim = hidem.Simulation(law="hertz", dt=3.2e-8, check_dt=False)
k = sim.add_material(mat)
sim.add_particles([[-10.005e-6, 0, 0], [10.005e-6, 0, 0]], 10e-6, material=k,
                  velocities=[[50, 0, 0], [-50, 0, 0]], ids=[11, 12])
outcome(sim, 100)
""")
    assert out["kind"] == "HidemInstabilityError", out
    msg = out["error"]
    assert "at step" in msg and "reduce dt" in msg
    assert "particles 11 and 12" in msg or "kinetic energy grows" in msg
    assert out["finite"]


def test_check_dt_refuses_a_step_above_the_impact_estimate():
    """With check_dt on (the default), the step of the previous test is refused before
    the run starts, saying what dt to use."""
    sim = hidem.Simulation(law="hertz", dt=3.2e-8)
    k = sim.add_material(STEEL10)
    sim.add_particles([[-10.005e-6, 0, 0], [10.005e-6, 0, 0]], 10e-6, material=k,
                      velocities=[[50, 0, 0], [-50, 0, 0]])
    with pytest.raises(ValueError, match=r"above the critical step .* use dt <="):
        sim.run(steps=1, progress=False)


# ---------------------------------------------------------------------------------------
# sizes and crowding
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_size_ratio_1_to_100(law):
    """A 0.1 mm sphere hitting a 10 mm sphere at 1 m/s (mass ratio 1e-6) in zero
    gravity: the estimate follows the small sphere, the run is stable, the restitution
    of the pair is as set (within 1 %) and momentum is conserved to round-off."""
    mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=0.5,
                         friction=0.5, kn=50.0)
    sim = _pair(law, mat, 1e-4, 1e-2, 1.0)
    sim.run(steps=int(2e-3 / sim.dt), progress=False)
    assert _rebound(sim, 1.0) == pytest.approx(0.5, rel=0.01)
    p, scale = _momentum(sim)
    assert np.all(np.abs(p) <= 1e-12 * scale)


def test_dense_cluster_released_overlapping():
    """150 spheres (r = 1 mm) thrown into a cube of side 3 r: they overlap by up to the
    whole radius and all sit in a few cells. Allowed by initial_overlap and max_overlap
    = 3, the estimate sees the overlaps and takes a step small enough: the cluster
    explodes stably (finite, momentum conserved to round-off in zero gravity, the energy
    ledger closes to 1 % of the elastic energy released)."""
    out = isolated(PRELUDE + """
rng = np.random.default_rng(5)
r = 1e-3
pos = rng.uniform(0, 3 * r, (150, 3))
mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=1.0, friction=0.0)
sim = hidem.Simulation(law="hertz", dt="auto", initial_overlap=3.0, max_overlap=3.0)
k = sim.add_material(mat)
sim.add_particles(pos, r, material=k)
sim.prepare()
el0 = sim.energies()["elastic"]
outcome(sim, 3000, el0=el0)
""")
    assert out["error"] is None and out["finite"], out
    assert np.all(np.abs(out["momentum"]) <= 1e-12 * out["momentum_scale"])
    assert abs(out["closure"]) < 1e-2 * out["el0"]


def test_cluster_overlapping_with_the_default_guard_is_refused():
    """The same cluster with the default initial_overlap is refused before it starts,
    naming the pair and the setting."""
    rng = np.random.default_rng(5)
    sim = hidem.Simulation(law="hertz", dt="auto")
    sim.add_material(hidem.SAND)
    with pytest.raises(ValueError, match=r"particles \d+ and \d+ overlap by .* "
                                         r"initial_overlap"):
        sim.add_particles(rng.uniform(0, 3e-3, (150, 3)), 1e-3)


def _overlapping_lattice(n_side, spacing=1.96):
    r = 1e-3
    g = np.arange(n_side) * spacing * r
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return pos, r


RELEASE = """
pos, r = None, 1e-3
g = np.arange({side}) * 1.96 * r
pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=0.5, friction=0.5)
sim = hidem.Simulation(law="{law}", dt="auto", initial_overlap=0.05)
k = sim.add_material(mat)
sim.add_particles(pos, r, material=k)
sim.prepare()
el0 = sim.energies()["elastic"]
outcome(sim, {steps}, el0=el0)
"""


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_released_overlapping_lattice(law):
    """A cubic lattice of 22^3 = 10648 spheres 2 % overlapping with each of their six
    neighbours, released in zero gravity without walls: stable, momentum conserved to
    round-off, the ledger closed to 1 % of the elastic energy released."""
    out = isolated(PRELUDE + RELEASE.format(side=22, law=law, steps=300), timeout=300)
    assert out["error"] is None and out["finite"], out
    assert np.all(np.abs(out["momentum"]) <= 1e-12 * out["momentum_scale"])
    assert abs(out["closure"]) < 1e-2 * out["el0"]


@pytest.mark.slow
def test_released_overlapping_1e5():
    """The same with 47^3 = 103823 spheres (slow)."""
    out = isolated(PRELUDE + RELEASE.format(side=47, law="hertz", steps=300), timeout=1200)
    assert out["n"] == 47 ** 3
    assert out["error"] is None and out["finite"], out
    assert np.all(np.abs(out["momentum"]) <= 1e-12 * out["momentum_scale"])
    assert abs(out["closure"]) < 1e-2 * out["el0"]


# ---------------------------------------------------------------------------------------
# gravity off, escaping, one particle, none
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_zero_gravity_gas_conserves_momentum(rng, law):
    """200 frictional spheres with random velocities in zero gravity and no walls: total
    momentum is conserved to round-off over 4000 steps of many collisions, and the ledger
    closes (dissipation booked)."""
    n = 200
    pos, rad = hidem.packing.random_box(n, 1e-3, (0, 0, 0), (0.02, 0.02, 0.02), rng=rng)
    mat = hidem.Material(young=5e7, poisson=0.25, density=2650.0, restitution=0.7,
                         friction=0.5, kn=1e4)
    sim = hidem.Simulation(law=law, dt="auto")
    k = sim.add_material(mat)
    v = rng.normal(0, 0.5, (n, 3))
    sim.add_particles(pos, rad, material=k, velocities=v,
                      angular_velocities=rng.normal(0, 50, (n, 3)))
    p0, _ = _momentum(sim)
    ke0 = sim.energies()["kinetic"]
    sim.run(steps=4000, progress=False)
    p1, scale = _momentum(sim)
    assert np.all(np.abs(p1 - p0) <= 1e-12 * max(scale, 1.0 * sim.masses.sum()))
    assert sim.counts()["cards_added"] > n           # there were collisions
    assert abs(sim.energies()["closure_error"]) < 1e-2 * ke0


def test_particles_escaping_far():
    """A cluster at rest and two spheres flying away at 1 km/s in opposite directions for
    1e5 steps (100 km): the hashed cells do not care about the extent, the run neither
    hangs nor grows memory, and the free flight is exact (velocity Verlet, no force)."""
    out = isolated(PRELUDE + """
r = 1e-3
sim = hidem.Simulation(law="hertz", dt=1e-3, check_dt=False)
k = sim.add_material(hidem.SAND)
pos = [[0, 0, 0], [2.5e-3, 0, 0], [0, 2.5e-3, 0], [10e-3, 0, 0], [-10e-3, 0, 0]]
vel = [[0, 0, 0]] * 3 + [[1e3, 1e2, 0], [-1e3, 0, -1e2]]
sim.add_particles(pos, r, material=k, velocities=vel)
outcome(sim, 100000)
""", timeout=120)
    assert out["error"] is None and out["finite"], out
    assert out["max_speed"] == pytest.approx(math.hypot(1e3, 1e2), rel=1e-12)


def test_particles_escaping_positions_exact():
    """In-process: a sphere flying at 1 km/s for 1e4 steps ends at x0 + v t to round-off,
    and the cluster it left behind is untouched."""
    sim = hidem.Simulation(law="hertz", dt=1e-3, check_dt=False)
    sim.add_material(hidem.SAND)
    sim.add_particles([[0, 0, 0], [2.5e-3, 0, 0], [10e-3, 0, 0]], 1e-3,
                      velocities=[[0, 0, 0], [0, 0, 0], [1e3, -2e2, 5e1]])
    sim.run(steps=10000, progress=False)
    x = sim.positions
    assert x[2] == pytest.approx([10e-3 + 1e4, -2e3, 5e2], rel=1e-12)
    assert np.all(x[:2] == [[0, 0, 0], [2.5e-3, 0, 0]])


def test_single_particle():
    """One elastic sphere (e = 1, no dashpot: the ledger error is O(dt^2), without the
    first-order dashpot booking) bouncing on a plane for 0.2 s (9 bounces): stable,
    finite, and the ledger closes to 1e-3 of m g h."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    k = sim.add_material(hidem.Material(young=5e7, poisson=0.25, density=2650.0,
                                        restitution=1.0, friction=0.0))
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, 0.005]], 1e-3, material=k)
    sim.run(duration=0.2, progress=False)
    e = sim.energies()
    m = sim.masses[0]
    assert np.all(np.isfinite(sim.positions))
    assert abs(e["closure_error"]) < 1e-3 * m * 9.81 * 0.005
    assert 0.0 < sim.positions[0, 2] < 0.0051


def test_no_particles():
    """No particles at all: the estimate is unbounded (the core returns huge(1.0), the
    docstring of critical_dt says inf), a run just advances the clock (dt="auto" too),
    and the ledger is zero."""
    sim = hidem.Simulation(law="hertz", dt=1e-4)
    sim.add_material(hidem.SAND)
    assert sim.critical_dt > 1e300
    sim.run(steps=10, progress=False)
    assert sim.step == 10 and sim.time == pytest.approx(1e-3)
    assert all(v == 0.0 for v in sim.energies().values())
    s2 = hidem.Simulation(law="linear", dt="auto")
    s2.add_material(hidem.SAND)
    s2.run(steps=3, progress=False)
    assert s2.step == 3 and s2.n == 0


# ---------------------------------------------------------------------------------------
# the critical-step estimate is conservative
# ---------------------------------------------------------------------------------------

def _lattice_scene(law, mats, walls, mur=0.0, e=0.5, squeeze=0.002, mu=0.5):
    """An FCC block of 4 x 4 x 4 cells (256 spheres, r = 1 mm) compressed by ``squeeze``
    of the diameter so every sphere touches its 12 neighbours (the stiffest packing of
    equal spheres), zero gravity, optionally boxed by rigid planes that touch it.
    ``mats`` > 1: the materials alternate sphere by sphere."""
    r = 1e-3
    a = 2 * math.sqrt(2) * r * (1 - squeeze)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = ((cells[:, None, :] + base[None]) * a).reshape(-1, 3) + r
    sim = hidem.Simulation(law=law, dt=1.0, initial_overlap=0.05)
    ks = []
    for i in range(mats):
        young = 5e7 * (30.0 ** i)
        ks.append(sim.add_material(hidem.Material(
            young=young, poisson=0.25, density=2650.0 * (1 + i), restitution=e,
            friction=mu, rolling_friction=mur, kn=1e4 * (30.0 ** i))))
    if walls:
        lo = pos.min(0) - r * (1 - squeeze)
        hi = pos.max(0) + r * (1 - squeeze)
        sim.add_walls(hidem.box(lo, hi))
    sim.add_particles(pos, r, material=np.arange(len(pos)) % mats)
    return sim


def _stable_at(sim, fraction, steps=2000):
    """Run at dt = fraction * critical_dt from a tiny random kick; stable = no guard
    error and no energy created beyond 1 % of the elastic energy."""
    sim.set_guard(check_dt=fraction <= 1.0)
    sim.dt = fraction * sim.critical_dt
    rng = np.random.default_rng(0)
    sim.velocities = 1e-4 * rng.standard_normal((sim.n, 3))
    sim.prepare()
    el0 = sim.energies()["elastic"] + sim.energies()["kinetic"]
    try:
        sim.run(steps=steps, progress=False)
    except HidemInstabilityError:
        return False
    # an unstable integration creates energy (closure > 0, growing); a stable one loses
    # a little to the first-order dashpot and slider booking (closure < 0)
    return sim.energies()["closure_error"] < 1e-2 * el0


CONSERVATIVE = [
    # law, materials, walls, rolling friction, restitution
    ("hertz", 1, False, 0.0, 0.5),
    ("hertz", 1, True, 0.0, 0.1),
    ("hertz", 2, True, 0.0, 0.5),
    ("hertz", 1, True, 0.4, 1.0),
    ("linear", 1, False, 0.0, 0.5),
    ("linear", 1, True, 0.0, 0.1),
    ("linear", 2, True, 0.0, 0.5),
    ("linear", 1, True, 0.4, 1.0),
]


@pytest.mark.parametrize("law,mats,walls,mur,e", CONSERVATIVE)
def test_estimate_is_conservative(law, mats, walls, mur, e):
    """At dt = critical_dt the compressed FCC block (12 contacts per sphere) is stable for
    both laws, single and mixed materials (E and kn 30x apart), with walls, with rolling
    friction, for e = 0.1 .. 1; at 4x the estimate it is not (so the check can fail and
    the estimate is within a small factor of the real limit)."""
    assert _stable_at(_lattice_scene(law, mats, walls, mur, e), 1.0)
    assert not _stable_at(_lattice_scene(law, mats, walls, mur, e), 4.0)


def test_estimate_follows_speed_and_overlap():
    """The Hertz estimate falls with the impact speed (the contact time ~ v^(-1/5)) and
    with the overlaps present; the linear one does not depend on either."""
    def est(law, speed, squeeze=0.0):
        s = hidem.Simulation(law=law, dt=1.0, initial_overlap=0.5)
        s.add_material(hidem.SAND)
        d = 2e-3 * (1 - squeeze)
        s.add_particles([[0, 0, 0], [d, 0, 0]], 1e-3, velocities=[[speed, 0, 0], [0, 0, 0]])
        return s.critical_dt
    h0, h1, h2 = est("hertz", 0.0), est("hertz", 10.0), est("hertz", 1000.0)
    assert h0 > h1 > h2
    # t ~ (m/k(delta))^(1/2), delta ~ v^(4/5): t ~ v^(-1/5) once the speed term rules
    assert h1 / h2 == pytest.approx(100.0 ** 0.2, rel=1e-6)
    assert est("hertz", 0.0, squeeze=0.01) < est("hertz", 0.0, squeeze=0.0001) <= h0
    assert est("linear", 0.0) == est("linear", 1000.0) == est("linear", 0.0, 0.01)
