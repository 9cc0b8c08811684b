"""Contact laws against the analytical benchmarks of Chung & Ooi (2011), "Benchmark tests
for verifying discrete element modelling codes at particle impact level", Granular
Matter 13:643-656, tests 1-3.

Every expected value is computed here from the closed-form theory (conftest.py:
hertz_impact, linear_impact); the engine is stepped with an observer after every step
(conftest.Recorder) and the contact start/end are the zero crossings of the overlap,
interpolated between steps.

Time steps: dt is a stated fraction of the contact time t_c. Velocity Verlet is second
order for the elastic force, so maxima and durations carry an O((dt/t_c)^2) error
(1e-5 at dt = t_c/500, far under the 1 % tolerance of Chung & Ooi's comparison). The
dashpot takes the full-step speed and the first and last steps of a contact the mean of
the continuous force over their kick (hidem_contact_normal), so the restitution is
within 7e-4 of e at dt="auto" wherever in a step the contact starts
(test_restitution_at_auto_whatever_the_start_phase); the tests of Chung & Ooi's
benchmark still use dt = t_c/2000.
"""

import math

import numpy as np
import pytest

import hidem

TOL = 0.01  # Chung & Ooi's acceptance: within 1 % of the theory


# ---------------------------------------------------------------------------------------
# the Hertz duration constant
# ---------------------------------------------------------------------------------------

def test_hertz_duration_constant(dem):
    """t_c = 2 delta_max / v * int_0^1 (1 - x^(5/2))^(-1/2) dx (Johnson 1985, 11.24).

    Quadrature of the integral (x = 1 - u^2 removes the end singularity; 64-point
    Gauss-Legendre is exact to ~1e-14 for the smooth result) against the Gamma-function
    form, then the two constants: 2 I = 2.9432 in front of delta_max / v, and
    2 I (15/16)^(2/5) = 2.868 in front of (m*^2 / (R* E*^2 v))^(1/5). (The latter is
    Johnson's 2.87; 2.9432 belongs to the delta_max / v form only.)"""
    u, w = np.polynomial.legendre.leggauss(64)
    u = 0.5 * (u + 1.0)
    w = 0.5 * w
    x = 1.0 - u * u
    integral = float(np.sum(w * 2.0 * u / np.sqrt(1.0 - x ** 2.5)))
    assert integral == pytest.approx(dem.hertz_integral(), rel=1e-12)
    assert 2.0 * integral == pytest.approx(2.9432, abs=1e-4)
    assert 2.0 * integral * (15.0 / 16.0) ** 0.4 == pytest.approx(2.868, abs=1e-3)


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------

def _pair_impact(dem, law, mat, radius, speed, dt, gap_fraction=1e-3):
    """Two equal spheres along x approaching at +-speed; returns (sim, recorder) with
    rows (t, overlap, |F on sphere 0|, F0x + F1x)."""
    sim = hidem.Simulation(law=law, dt=dt)
    k = sim.add_material(mat)
    gap = gap_fraction * radius
    sim.add_particles([[-radius - gap / 2, 0, 0], [radius + gap / 2, 0, 0]], radius,
                      material=k, velocities=[[speed, 0, 0], [-speed, 0, 0]])

    def row(s):
        p, f = s.positions, s.forces
        return (s.time, 2 * radius - np.linalg.norm(p[1] - p[0]), np.linalg.norm(f[0]),
                f[0, 0] + f[1, 0])

    return sim, dem.Recorder(sim, row)


def _wall_impact(dem, law, mat, radius, speed, dt, gap_fraction=1e-3):
    """A sphere falling (no gravity) at speed onto the rigid plane z = 0."""
    sim = hidem.Simulation(law=law, dt=dt)
    k = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))   # material=None: rigid
    sim.add_particles([[0, 0, radius * (1 + gap_fraction)]], radius, material=k,
                      velocities=[[0, 0, -speed]])

    def row(s):
        f = s.forces[0]
        return (s.time, radius - s.positions[0, 2], np.linalg.norm(f),
                f[2] + s.wall_state(0)["force"][2])

    return sim, dem.Recorder(sim, row)


def _measure(dem, rec):
    a = rec.array()
    t, d, f = a[:, 0], a[:, 1], a[:, 2]
    t0, t1, _, _ = dem.crossings(t, d)
    return {"delta_max": d.max(), "force_max": f.max(), "duration": t1 - t0,
            "newton": np.abs(a[:, 3]).max()}


def _rel(a, b):
    return abs(a / b - 1.0)


# ---------------------------------------------------------------------------------------
# Test 1: two glass spheres, head-on, elastic
# ---------------------------------------------------------------------------------------

def test_chung_ooi_1_glass_spheres(dem):
    """R = 10 mm, E = 48 GPa, nu = 0.20, rho = 2800, +-10 m/s, e = 1, mu = 0.
    Theory: m* = m/2, R* = R/2, E* = E / (2 (1 - nu^2)), v = 20 m/s relative."""
    R, E, nu, rho, v = 0.010, 48e9, 0.20, 2800.0, 10.0
    mat = hidem.Material(young=E, poisson=nu, density=rho, restitution=1.0, friction=0.0)
    th = dem.hertz_impact(dem.sphere_mass(R, rho) / 2, R / 2, dem.estar_pair(E, nu, E, nu),
                          2 * v)
    dt = th["duration"] / 500
    sim, rec = _pair_impact(dem, "hertz", mat, R, v, dt)
    sim.run(steps=int((1e-3 * R / (2 * v) + 1.3 * th["duration"]) / dt), progress=False)
    got = _measure(dem, rec)
    print(f"\n[chung-ooi 1] " + ", ".join(
        f"{k} err {_rel(got[k], th[k]):.2e}" for k in ("delta_max", "force_max", "duration")))
    for key in ("delta_max", "force_max", "duration"):
        assert _rel(got[key], th[key]) < TOL, (key, got[key], th[key])
    # elastic: both spheres leave at their impact speed (e = 1, energy conserved)
    vel = sim.velocities
    assert vel[0, 0] == pytest.approx(-v, rel=1e-4)
    assert vel[1, 0] == pytest.approx(v, rel=1e-4)
    # Newton's third law: the pair force is added once with opposite signs
    assert got["newton"] == 0.0


# ---------------------------------------------------------------------------------------
# Test 2: sphere on a rigid plane, elastic
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,E,nu,rho", [("aluminium alloy", 70e9, 0.30, 2699.0),
                                           ("softer, lighter", 40e9, 0.35, 1800.0)])
def test_chung_ooi_2_sphere_on_rigid_plane(dem, name, E, nu, rho):
    """R = 0.1 m at 0.2 m/s onto a rigid plane (hidem.Plane, material=None):
    E* = E / (1 - nu^2), R* = R, m* = m. The aluminium alloy is Chung & Ooi's; the
    second set (of the order of their magnesium alloy) shows the scaling holds."""
    R, v = 0.10, 0.2
    mat = hidem.Material(young=E, poisson=nu, density=rho, restitution=1.0, friction=0.0)
    th = dem.hertz_impact(dem.sphere_mass(R, rho), R, dem.estar_pair(E, nu), v)
    dt = th["duration"] / 500
    sim, rec = _wall_impact(dem, "hertz", mat, R, v, dt)
    sim.run(steps=int((1e-3 * R / v + 1.3 * th["duration"]) / dt), progress=False)
    got = _measure(dem, rec)
    print(f"\n[chung-ooi 2, {name}] " + ", ".join(
        f"{k} err {_rel(got[k], th[k]):.2e}" for k in ("delta_max", "force_max", "duration")))
    for key in ("delta_max", "force_max", "duration"):
        assert _rel(got[key], th[key]) < TOL, (name, key, got[key], th[key])
    assert sim.velocities[0, 2] == pytest.approx(v, rel=1e-4)
    # the wall takes the reaction, -F, at every step
    assert got["newton"] == 0.0


# ---------------------------------------------------------------------------------------
# Test 3: restitution, both laws, sphere-plane and sphere-sphere
# ---------------------------------------------------------------------------------------

ALUMINA = dict(young=380e9, poisson=0.23, density=4000.0)
R3, V3, KN3 = 2.5e-3, 3.9, 1.0e6     # m, m/s, N/m (linear law)


@pytest.mark.parametrize("partner", ["plane", "sphere"])
@pytest.mark.parametrize("law", ["hertz", "linear"])
@pytest.mark.parametrize("e", [0.2, 0.4, 0.6, 0.8, 1.0])
def test_chung_ooi_3_restitution(dem, e, law, partner):
    """Alumina R = 2.5 mm at 3.9 m/s (each sphere in the sphere-sphere case), e given.
    The rebound speed ratio (relative normal velocity out / in) must be e within 1 %.
    Linear law: kn = 1e6 N/m; the overlap's duration is checked too, against the clipped
    law's (phi + sin phi) / omega_d, phi = 2 arccos(zeta) (conftest.linear_impact; about
    51 us for the plane at e = 1)."""
    mat = hidem.Material(restitution=e, friction=0.0, kn=KN3, **ALUMINA)
    m = dem.sphere_mass(R3, ALUMINA["density"])
    wall = partner == "plane"
    mstar, rstar = (m, R3) if wall else (m / 2, R3 / 2)
    vrel = V3 if wall else 2 * V3
    if law == "hertz":
        es = (dem.estar_pair(ALUMINA["young"], ALUMINA["poisson"]) if wall else
              dem.estar_pair(ALUMINA["young"], ALUMINA["poisson"], ALUMINA["young"],
                             ALUMINA["poisson"]))
        tc = dem.hertz_impact(mstar, rstar, es, vrel)["duration"]   # elastic duration
    else:
        lin = dem.linear_impact(mstar, KN3, e, vrel)
        tc = lin["duration"]
    dt = tc / 2000
    if wall:
        sim, rec = _wall_impact(dem, law, mat, R3, V3, dt)
    else:
        sim, rec = _pair_impact(dem, law, mat, R3, V3, dt)
    # damping lengthens a Hertz contact (about 1.3 t_c at e = 0.2): run 2 t_c after it
    sim.run(steps=int((1e-3 * R3 / vrel + 2.0 * tc) / dt), progress=False)
    c = sim.counts()
    assert c["pair_contacts"] + c["wall_contacts"] == 0, "the contact has not ended"
    vel = sim.velocities
    out = vel[0, 2] if wall else vel[1, 0] - vel[0, 0]
    e_got = out / vrel
    got = _measure(dem, rec)
    print(f"\n[chung-ooi 3, {law}, {partner}, e={e}] e err {_rel(e_got, e):.2e}"
          + (f", t_c err {_rel(got['duration'], tc):.2e}" if law == "linear" or e == 1 else ""))
    assert _rel(e_got, e) < TOL, (law, partner, e, e_got)
    if law == "linear":
        assert _rel(got["duration"], tc) < TOL, (got["duration"], tc)
        if e == 1.0:
            assert _rel(got["delta_max"], lin["delta_max"]) < TOL
            assert _rel(got["force_max"], lin["force_max"]) < TOL
    elif e == 1.0:
        assert _rel(got["duration"], tc) < TOL


# ---------------------------------------------------------------------------------------
# partners with prescribed motion
# ---------------------------------------------------------------------------------------

def _alumina_impact_dt(dem, law, e, vrel):
    """dt = t_c / 2000 of a sphere on a rigid partner (as in test 3)."""
    m = dem.sphere_mass(R3, ALUMINA["density"])
    if law == "hertz":
        es = dem.estar_pair(ALUMINA["young"], ALUMINA["poisson"])
        return dem.hertz_impact(m, R3, es, vrel)["duration"] / 2000
    return dem.linear_impact(m, KN3, e, vrel)["duration"] / 2000


@pytest.mark.parametrize("law", ["hertz", "linear"])
@pytest.mark.parametrize("e", [0.5, 1.0])
def test_moving_wall_impact(dem, law, e):
    """A rigid plane moving at u into a resting sphere: in the wall's frame the sphere
    arrives at -u and leaves at e u, so it leaves at (1 + e) u (within 1 %, as test 3).
    The wall's work is booked: boundary_work = kinetic energy + dissipated, the ledger
    closing to 1e-3 of it (first order in dt / t_c, see test_motion); for e = 1 it is
    m (2u)^2 / 2."""
    u = 0.5
    mat = hidem.Material(restitution=e, friction=0.0, kn=KN3, **ALUMINA)
    sim = hidem.Simulation(law=law, dt=_alumina_impact_dt(dem, law, e, u))
    k = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (1, 0, 0), velocity=(u, 0, 0)))
    sim.add_particles([[R3 * 1.001, 0, 0]], R3, material=k)
    sim.run(steps=6000, progress=False)
    assert sim.counts()["wall_contacts"] == 0
    v = sim.velocities[0, 0]
    assert _rel(v, (1 + e) * u) < TOL, v
    en = sim.energies()
    assert abs(en["closure_error"]) < 1e-3 * en["boundary_work"]
    if e == 1.0:
        m = sim.masses[0]
        assert en["boundary_work"] == pytest.approx(0.5 * m * (2 * u) ** 2, rel=1e-3)
    # the wall has moved with its prescribed velocity, whatever the contact did
    assert sim.wall_state(0)["point"][0] == pytest.approx(u * sim.time, rel=1e-12)


@pytest.mark.parametrize("regions", [1, 8])
@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_restitution_against_a_prescribed_sphere(dem, law, regions):
    """A prescribed (fixed) sphere is an immovable partner, like a wall: a free sphere
    bouncing off it must leave at e times its impact speed (within 1 %), as it does off a
    rigid plane (LAMMPS's convention for frozen particles: m* = the free mass)."""
    e, v = 0.5, 1.0
    mat = hidem.Material(restitution=e, friction=0.0, kn=KN3, **ALUMINA)
    sim = hidem.Simulation(law=law, dt=_alumina_impact_dt(dem, law, e, v), regions=regions)
    k = sim.add_material(mat)
    sim.add_particles([[0, 0, 0], [2 * R3 * 1.001, 0, 0], [0.1, 0.1, 0.1]], R3, material=k,
                      velocities=[[0, 0, 0], [-v, 0, 0], [0, 0, 0]],
                      fixed=[True, False, False])
    sim.run(steps=6000, progress=False)
    assert sim.counts()["pair_contacts"] == 0
    assert np.array_equal(sim.velocities[0], [0, 0, 0])
    assert _rel(sim.velocities[1, 0] / v, e) < TOL, sim.velocities[1, 0]


# ---------------------------------------------------------------------------------------
# the same impact on every kind of wall, faces, edges and corners
# ---------------------------------------------------------------------------------------

_SQUARE = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]
_DIAG = np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
_EDGE = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
# (wall, contact point on the wall, unit normal from it to the sphere centre)
_WALLS = {
    "plane": (lambda: hidem.Plane((0, 0, 0), (0, 0, 1)), (0.3, 0.2, 0), (0, 0, 1)),
    "polygon face": (lambda: hidem.Polygon(_SQUARE), (0.3, 0.2, 0), (0, 0, 1)),
    "polygon back face": (lambda: hidem.Polygon(_SQUARE), (0.3, 0.2, 0), (0, 0, -1)),
    "polygon edge": (lambda: hidem.Polygon(_SQUARE), (1, 0.3, 0), _EDGE),
    "polygon corner": (lambda: hidem.Polygon(_SQUARE), (1, 1, 0), _DIAG),
    "drum (inside)": (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), 1.0, inside=True),
                      (1, 0, 0), (-1, 0, 0)),
    "post (outside)": (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), 0.05, inside=False),
                       (0, 0.05, 0), (0, 1, 0)),
}


@pytest.mark.parametrize("kind", list(_WALLS))
def test_chung_ooi_2_on_every_wall_kind(dem, kind):
    """Test 2 (aluminium alloy, R = 0.1 m, 0.2 m/s, elastic) against each wall kind, the
    sphere moving along the normal of the contact point: a wall is a rigid partner of
    infinite radius in every case (R* = R, hidem_contact), so the Hertz maxima and the
    duration are those of the plane (within 1 %), the sphere leaves straight back, and
    the overlap is measured here from the geometry (distance of the centre to the
    contact point)."""
    R, v, E, nu, rho = 0.10, 0.2, 70e9, 0.30, 2699.0
    make, cp, nrm = _WALLS[kind]
    cp, nrm = np.array(cp, float), np.array(nrm, float)
    mat = hidem.Material(young=E, poisson=nu, density=rho, restitution=1.0, friction=0.0)
    th = dem.hertz_impact(dem.sphere_mass(R, rho), R, dem.estar_pair(E, nu), v)
    dt = th["duration"] / 500
    sim = hidem.Simulation(law="hertz", dt=dt)
    k = sim.add_material(mat)
    sim.add_wall(make())
    sim.add_particles([cp + (R * 1.001) * nrm], R, material=k, velocities=[-v * nrm])
    rec = dem.Recorder(sim, lambda s: (s.time, R - np.linalg.norm(s.positions[0] - cp),
                                       np.linalg.norm(s.forces[0]), 0.0))
    sim.run(steps=int((1e-3 * R / v + 1.3 * th["duration"]) / dt), progress=False)
    got = _measure(dem, rec)
    for key in ("delta_max", "force_max", "duration"):
        assert _rel(got[key], th[key]) < TOL, (kind, key, got[key], th[key])
    assert np.allclose(sim.velocities[0], v * nrm, rtol=0, atol=1e-5 * v)


# ---------------------------------------------------------------------------------------
# oblique impact, gross sliding (Chung & Ooi tests 6-7, the high-angle end)
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("mu", [0.1, 0.3])
@pytest.mark.parametrize("e", [1.0, 0.5])
def test_oblique_impact_in_gross_sliding(dem, e, mu):
    """Alumina sphere (R = 2.5 mm) onto a rigid plane at v_n = 3.9 m/s with a tangential
    speed three times the limit of gross sliding, tan(theta) > 7/2 mu (1 + e) (Maw,
    Barber & Fawcett 1976; Wu, Thornton & Li 2003): the contact slides throughout, so
    the tangential impulse is mu times the normal one and

        v_t' = v_t - mu (1 + e) v_n,   omega' R = 5/2 mu (1 + e) v_n  (I = 2/5 m R^2).

    The normal force is clipped at zero (hidem_contact_normal), so the slider acts at
    mu F_n at every step in contact and the tangential speed change is mu (1 + e) v_n
    within 1e-3 (e itself is within 1e-4 at dt = t_c/2000), the spin within 1 % (the
    lever arm is the contact point's R - delta, which lowers it by <delta>/R ~ 0.3 %).
    (With an unclipped dashpot the force pulls at the end of a damped contact, friction
    is zero there, and v_t' missed by +3.4 % at e = 0.5.)"""
    R, vn = R3, V3
    mat = hidem.Material(restitution=e, friction=mu, **ALUMINA)
    vt = 3 * 3.5 * mu * (1 + e) * vn
    m = dem.sphere_mass(R, ALUMINA["density"])
    th = dem.hertz_impact(m, R, dem.estar_pair(ALUMINA["young"], ALUMINA["poisson"]), vn)
    dt = th["duration"] / 2000
    sim = hidem.Simulation(law="hertz", dt=dt)
    k = sim.add_material(mat)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, R * 1.0001]], R, material=k, velocities=[[vt, 0, -vn]])
    rec = dem.Recorder(sim, lambda s: (s.forces[0, 2], s.forces[0, 0]))
    sim.run(steps=int((1e-4 * R / vn + 2.0 * th["duration"]) / dt), progress=False)
    assert sim.counts()["wall_contacts"] == 0
    v, w = sim.velocities[0], sim.angular_velocities[0]
    dvt = vt - v[0]
    fz, fx = rec.array().T
    # the normal force never pulls, and the slider acts at the limit at every step in
    # contact: F_t = -mu F_n
    assert fz.min() >= 0.0
    touching = fz != 0
    assert np.allclose(fx[touching], -mu * fz[touching], rtol=1e-9, atol=0)
    # velocity Verlet applies each force for dt (two half kicks): impulse = sum F dt
    assert dvt == pytest.approx(mu * fz.sum() * dt / m, rel=1e-6)
    assert v[2] == pytest.approx(e * vn, rel=1e-3)
    slide = mu * (1 + e) * vn
    print(f"\n[oblique, e={e}, mu={mu}] dv_t err {dvt / slide - 1:.2e}, "
          f"omega R err {w[1] * R / (2.5 * slide) - 1:.2e}")
    assert dvt == pytest.approx(slide, rel=1e-3)
    assert w[1] * R == pytest.approx(2.5 * slide, rel=0.01)


# ---------------------------------------------------------------------------------------
# restitution and the friction impulse at dt="auto", wherever in a step a contact starts
# ---------------------------------------------------------------------------------------

E_SWEEP = [0.1, 0.3, 0.5, 0.7, 0.9, 0.99]
PHASES = (np.arange(8) + 0.5) / 8


def _impact_at_auto(law, e, partner, phase, mu=0.0, slide_factor=0.0):
    """Alumina R = 2.5 mm at 3.9 m/s (each sphere for a pair) onto a rigid plane or a
    second sphere, dt = "auto", the gap chosen so that the contact starts ``phase`` of a
    step after the third step. With mu > 0 a tangential speed slide_factor times the
    limit of gross sliding, 7/2 mu (1 + e) v_n (for a pair of equal spheres the
    tangential and normal inverse masses are 7/m and 2/m, the same ratio as for a sphere
    on a plane). Returns (e from the velocities, J_t / (mu J_n), J_n [N s], sim): the
    impulses are the sums over the steps of the contact force (sim.forces, which
    velocity Verlet applies for dt) split along the normal of the same step."""
    mat = hidem.Material(restitution=e, friction=mu, kn=KN3, **ALUMINA)
    sim = hidem.Simulation(law=law, dt="auto")
    k = sim.add_material(mat)
    vn = V3 if partner == "plane" else 2 * V3
    vt = slide_factor * 3.5 * mu * (1 + e) * vn
    if partner == "plane":
        sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
        sim.add_particles([[0, 0, 1.0]], R3, material=k, velocities=[[vt, 0, -vn]])
    else:
        sim.add_particles([[-1.0, 0, 0], [1.0, 0, 0]], R3, material=k,
                          velocities=[[V3, vt / 2, 0], [-V3, -vt / 2, 0]])
    dt = sim.dt                      # what "auto" takes when the run starts
    gap = vn * dt * (3 + phase)
    if partner == "plane":
        sim.positions = [[0, 0, R3 + gap]]
    else:
        sim.positions = [[-R3 - gap / 2, 0, 0], [R3 + gap / 2, 0, 0]]

    def row(s):
        p, f = s.positions, s.forces
        if partner == "plane":
            n, fo = np.array([0.0, 0.0, 1.0]), f[0]
        else:
            n, fo = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0]), f[1]
        fn = fo @ n
        return (fn, np.linalg.norm(fo - fn * n))

    rec = []
    obs = sim.attach(lambda s: rec.append(row(s)), every=1)
    for _ in range(40):
        sim.run(steps=50, progress=False)
        c = sim.counts()
        if c["pair_contacts"] + c["wall_contacts"] == 0 and any(r[0] for r in rec):
            break
    sim.detach(obs)
    assert sim.dt == dt
    assert c["pair_contacts"] + c["wall_contacts"] == 0, "the contact has not ended"
    v = sim.velocities
    e_got = v[0, 2] / vn if partner == "plane" else (v[1, 0] - v[0, 0]) / vn
    jn, jt = np.array(rec).sum(axis=0) * dt
    return e_got, (jt / (mu * jn) if mu > 0 else float("nan")), jn, sim


@pytest.mark.parametrize("partner", ["plane", "sphere"])
@pytest.mark.parametrize("law", ["hertz", "linear"])
@pytest.mark.parametrize("e", E_SWEEP + [0.999])
def test_restitution_at_auto_whatever_the_start_phase(e, law, partner):
    """At dt="auto" (for these impacts t_c / 40 to t_c / 8) the restitution is within
    0.5 % of e for every start phase of the contact within a step (8 phases, off the
    step's ends), and never above 1. Measured: within 2.8e-4 (linear) and 6.7e-4
    (Hertz) over 20 phases. Before the clipping, the full-step dashpot and the first- and
    last-step impulses (hidem_contact_normal) the linear law's e = 0.5 ranged over
    -0.65 % .. +1.38 % (plane) and -2.5 % .. +0.38 % (sphere) with the phase, e = 0.1
    down to -5.3 %, e = 0.999 up to 1.0013 e (above 1); Hertz e = 0.1 -1.95 %.
    (A contact that starts exactly at a step, to round-off, may take the old impulse
    once: where its first step is decided by delta + vn dt <= 0, the sign of a
    difference of rounded numbers.)"""
    got = np.array([_impact_at_auto(law, e, partner, ph)[0] for ph in PHASES])
    err = got / e - 1.0
    print(f"\n[auto dt, {law}, {partner}, e={e}] e err {err.min():+.2e} .. {err.max():+.2e}")
    assert np.all(np.abs(err) < 5e-3), err
    assert np.all(got < 1.0), got


@pytest.mark.parametrize("partner", ["plane", "sphere"])
@pytest.mark.parametrize("law", ["hertz", "linear"])
@pytest.mark.parametrize("e", E_SWEEP)
def test_friction_impulse_in_gross_sliding_at_auto(e, law, partner):
    """In gross sliding (3x the limit) the tangential impulse is mu times the normal
    impulse (rigid-body impact theory, Maw, Barber & Fawcett 1976) within 0.2 %, for both
    laws, on a plane and between two spheres, at dt="auto" and two start phases; on the
    plane e within 0.5 % as well, and the ratio from the velocities too. The normal force
    is clipped at zero, so no step has friction capped at zero while the normal force
    pulls: measured within 3e-15 (round-off). Before the clipping
    J_t / (mu J_n) = 1 + (tension fraction): +13.9 % at e = 0.1, +7.5 % at 0.3, +3.4 % at
    0.5, +1.1 % at 0.7, +0.1 % at 0.9."""
    for ph in (0.25, 0.7):
        e_got, ratio, jn, sim = _impact_at_auto(law, e, partner, ph, mu=0.3,
                                                slide_factor=3.0)
        print(f"\n[gross sliding, {law}, {partner}, e={e}, phase {ph}] "
              f"J_t/(mu J_n) - 1 = {ratio - 1:+.2e}, e err {e_got / e - 1:+.2e}")
        assert ratio == pytest.approx(1.0, rel=2e-3)
        if partner == "plane":
            # the same from the velocities: J_n = m (v_n' + v_n), J_t = m (v_t - v_t')
            v = sim.velocities[0]
            vt0 = 3.0 * 3.5 * 0.3 * (1 + e) * V3
            assert (vt0 - v[0]) / (0.3 * (v[2] + V3)) == pytest.approx(1.0, rel=2e-3)
            assert _rel(e_got, e) < 5e-3
        # (a sliding pair has no single normal: the spheres pass each other at 3x the
        # sliding limit, the line of centres turns by a few degrees and the tangential
        # speed opens the gap, so its e is not the frictionless one; that e is held by
        # test_restitution_at_auto_whatever_the_start_phase)
        assert jn > 0.0


# ---------------------------------------------------------------------------------------
# two different materials and radii: the combining rules
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("order", ["glass first", "steel first"])
def test_mixed_pair_combining_rules(dem, order):
    """A glass sphere (R = 10 mm) and a steel one (R = 4 mm) head-on at 2 m/s each:
    1/E* = sum (1 - nu^2)/E, R* = R1 R2 / (R1 + R2), m* = m1 m2 / (m1 + m2)
    (hidem_materials; Johnson 1985) give the Hertz maxima and duration (elastic run,
    within 1 %), and with e1 = 0.9, e2 = 0.6 the restitution of the pair is their
    geometric mean sqrt(e1 e2) (within 1 %). Either particle may own the card."""
    glass = hidem.Material(young=48e9, poisson=0.20, density=2800.0, friction=0.0)
    steel = hidem.Material(young=208e9, poisson=0.30, density=7850.0, friction=0.0)
    r1, r2, v = 0.010, 0.004, 2.0
    m1, m2 = dem.sphere_mass(r1, 2800.0), dem.sphere_mass(r2, 7850.0)
    th = dem.hertz_impact(m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2),
                          dem.estar_pair(48e9, 0.20, 208e9, 0.30), 2 * v)
    dt = th["duration"] / 1000
    for e1, e2 in ((1.0, 1.0), (0.9, 0.6)):
        sim = hidem.Simulation(law="hertz", dt=dt)
        a = sim.add_material(hidem.Material(**{**glass.__dict__, "restitution": e1}))
        b = sim.add_material(hidem.Material(**{**steel.__dict__, "restitution": e2}))
        gap = 1e-4 * r2
        spheres = [([-r1 - gap / 2, 0, 0], r1, a, [v, 0, 0]),
                   ([r2 + gap / 2, 0, 0], r2, b, [-v, 0, 0])]
        if order == "steel first":
            spheres.reverse()
        for p, r, mat, vel in spheres:
            sim.add_particles([p], r, material=mat, velocities=[vel])
        ig, ist = (0, 1) if order == "glass first" else (1, 0)

        def row(s):
            p, f = s.positions, s.forces
            return (s.time, r1 + r2 - np.linalg.norm(p[1] - p[0]), np.linalg.norm(f[0]),
                    f[0, 0] + f[1, 0])

        rec = dem.Recorder(sim, row)
        sim.run(steps=int((gap / (2 * v) + 2.0 * th["duration"]) / dt), progress=False)
        vel = sim.velocities
        e_got = (vel[ist, 0] - vel[ig, 0]) / (2 * v)
        assert _rel(e_got, math.sqrt(e1 * e2)) < TOL, (e1, e2, e_got)
        # momentum is conserved whatever the damping
        p_out = m1 * vel[ig, 0] + m2 * vel[ist, 0]
        assert abs(p_out - (m1 - m2) * v) < 1e-9 * (m1 + m2) * v
        if e1 == 1.0:
            got = _measure(dem, rec)
            for key in ("delta_max", "force_max", "duration"):
                assert _rel(got[key], th[key]) < TOL, (key, got[key], th[key])
