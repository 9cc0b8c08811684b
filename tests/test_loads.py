"""Pressure loads (fortran/hidem_loads.f90, hidem/loads.py; docs/loads.md).

The pulse P(t) = P0 xi (exp(-alpha t) - exp(-beta t)) of a detonation in a borehole (the
double-exponential form used for blasting loads since Duvall 1953, "Strain-wave shapes in
rock near explosions", Geophysics 18:310; HiDEM's blasting runs used a measured curve of
this shape). Expected values come from integrating the pulse in closed form:
int_0^T P dt = P0 xi ((1 - e^(-alpha T)) / alpha - (1 - e^(-beta T)) / beta).
"""

import math

import numpy as np
import pytest

import hidem
from hidem import BondMaterial, HidemError
from hidem import loads as hl

R = 1.0e-3
RHO = 2600.0
P0, ALPHA, BETA = 2.0e6, 2.0e4, 2.0e5      # Pa, 1/s, 1/s: peak at ~12.8 us


def _material(restitution=1.0):
    return hidem.Material(young=1e9, poisson=0.25, density=RHO, restitution=restitution,
                          friction=0.0, kn=1e6)


def _gas(n=40, seed=3, sort_every=1000, velocities=True):
    """Spheres far apart (no contact ever), with random velocities: each moves alone."""
    rng = np.random.default_rng(seed)
    x = np.stack(np.meshgrid(*(np.arange(4),) * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = x * 10 * R
    sim = hidem.Simulation(law="linear", dt=1e-7, skin=0.5 * R, sort_every=sort_every)
    sim.add_material(_material())
    v = rng.normal(0, 1.0, x.shape) if velocities else None
    sim.add_particles(x.astype(float), R, velocities=v)
    return sim


def _impulse(T, P0=P0, alpha=ALPHA, beta=BETA):
    xi = hl.pulse_xi(alpha, beta)
    return P0 * xi * ((1 - math.exp(-alpha * T)) / alpha - (1 - math.exp(-beta * T)) / beta)


def test_pulse_peaks_at_P0_at_its_peak_time():
    """The core's pulse is 0 before t0, peaks at t* = ln(beta/alpha)/(beta - alpha) with
    the value P0 (the normalisation xi), and is below P0 on either side."""
    sim = _gas(velocities=False)
    t0 = 3e-6
    sim.add_pressure_load([0], [[1.0, 0, 0]], [1e-6], P0=P0, alpha=ALPHA, beta=BETA, t0=t0)
    ts = math.log(BETA / ALPHA) / (BETA - ALPHA)
    p = hl.pulse_pressure(sim, [0.0, t0 - 1e-9, t0, t0 + ts, t0 + 0.9 * ts, t0 + 1.1 * ts])
    assert p[0] == p[1] == p[2] == 0.0
    assert p[3] == pytest.approx(P0, rel=1e-14)       # the formula, to round-off
    assert p[4] < P0 and p[5] < P0
    info = sim.pressure_load()
    assert info["peak_time"] == pytest.approx(ts, rel=1e-15)
    assert info["xi"] == pytest.approx(hl.pulse_xi(ALPHA, BETA), rel=1e-14)


def test_free_particle_impulse_and_energy():
    """A free sphere under the pulse: its momentum is A int P dt (velocity Verlet sums the
    force by the trapezoid rule: relative error (beta dt)^2 / 12 ~ 3e-5 at most, here
    below 1e-5 over the whole pulse), and its kinetic energy equals the ledger's external
    work to round-off (the core books exactly the work the integrator gives)."""
    sim = _gas(n=1, velocities=False)
    A = 2.5e-6
    n = np.array([0.6, 0.0, 0.8])
    sim.add_pressure_load([0], [n * 3.0], [A], P0=P0, alpha=ALPHA, beta=BETA)
    T = 3e-4                                  # 6 decay times: the pulse is 2.5e-3 of its peak
    sim.run(steps=3000, progress=False)
    m = RHO * 4 / 3 * math.pi * R**3
    p_expect = A * _impulse(T)
    v = sim.velocities[0]
    assert np.linalg.norm(v) * m == pytest.approx(p_expect, rel=1e-5)
    assert np.allclose(v / np.linalg.norm(v), n, atol=1e-14)       # along the unit direction
    e = sim.energies()
    assert e["external_work"] == pytest.approx(e["kinetic"], rel=1e-12)
    assert abs(e["closure_error"]) < 1e-12 * e["kinetic"]
    f = sim.pressure_load()["force"][0]
    assert np.allclose(f, hl.pulse_pressure(sim, sim.time)[0] * A * n, rtol=1e-13)


def test_loads_follow_their_particles_through_spatial_sorts():
    """Particles moving alone, the load on a few by user index: a run with a spatial sort
    at every rebuild and one that never sorts give the same bits in the user's order
    (each particle's arithmetic is its own), and only the loaded particles are pushed."""
    ids = [3, 17, 30]
    dirs = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]
    out = []
    for every in (1, 0):
        sim = _gas(sort_every=every)
        v0 = sim.velocities
        sim.add_pressure_load(ids, dirs, [1e-6] * 3, P0=P0, alpha=ALPHA, beta=BETA)
        sim.run(steps=2000, progress=False)
        assert sim.counts()["rebuilds"] > 5
        out.append((sim.positions, sim.velocities))
        other = np.setdiff1d(np.arange(sim.n), ids)
        assert np.array_equal(sim.velocities[other], v0[other])
        assert np.all(np.abs(sim.velocities[ids] - v0[ids]).max(axis=1) > 1e-3)
    assert np.array_equal(out[0][0], out[1][0])
    assert np.array_equal(out[0][1], out[1][1])


def test_loads_in_a_divided_run_as_undivided():
    """The load is applied after the division's boundary forces are delivered: a divided
    run of particles moving alone gives the undivided run's bits."""
    out = []
    for regions in (1, (2, 2, 1)):
        rng = np.random.default_rng(3)
        x = np.stack(np.meshgrid(*(np.arange(4),) * 3, indexing="ij"), -1).reshape(-1, 3)
        sim = hidem.Simulation(law="linear", dt=1e-7, skin=0.5 * R, regions=regions)
        sim.add_material(_material())
        sim.add_particles(x * 10.0 * R, R, velocities=rng.normal(0, 1.0, x.shape))
        sim.add_pressure_load([0, 21, 63], [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
                              [1e-6] * 3, P0=P0, alpha=ALPHA, beta=BETA)
        sim.run(steps=1500, progress=False)
        out.append(sim.velocities)
    assert np.array_equal(out[0], out[1])


def _bonded_block(nx=6, load=True, P=P0, restitution=1.0):
    """A small SC bonded block, the pulse on the particles of one face pushing inwards."""
    a = 2 * R + 1e-3 * R
    g = np.stack(np.meshgrid(*(np.arange(nx),) * 3, indexing="ij"), -1).reshape(-1, 3)
    x = g * a
    sim = hidem.Simulation(law="linear", dt=2e-8, skin=0.1 * R)
    sim.add_material(_material(restitution))
    sim.add_particles(x, R)
    sim.bond(within=2e-3 * R, material=BondMaterial(young=1e9, tensile_strength=3e6,
                                                      shear_strength=6e6,
                                                      weibull_modulus=3.0, seed=2))
    if load:
        face = np.flatnonzero(g[:, 0] == 0)
        sim.add_pressure_load(face, np.tile([1.0, 0.0, 0.0], (len(face), 1)),
                              np.full(len(face), a * a), P0=P, alpha=ALPHA, beta=BETA)
    return sim


def test_bonded_block_ledger_closes_under_the_pulse():
    """The load's work is booked as external work: a bonded block pushed by the pulse
    (bonds breaking) closes its ledger within 1e-3 of the energy that came in."""
    sim = _bonded_block(P=4e7)
    sim.run(steps=3000, progress=False)
    e = sim.energies()
    assert e["external_work"] > 0
    assert e["bond_released"] > 0                # some bonds broke
    assert abs(e["closure_error"]) < 1e-3 * e["external_work"]


def test_restart_mid_pulse_continues_bit_for_bit(tmp_path):
    """A checkpoint taken while the pulse acts carries the load (section of flag bit
    17, with the last step's load forces): the restart continues bit for bit; the
    Python encoder writes the bytes the core wrote, and the HDF5 copy converts back."""
    from hidem import checkpoint
    sim = _bonded_block(P=4e7)
    sim.run(steps=700, progress=False)
    path = tmp_path / "loaded.chk"
    checkpoint.write(sim, path)
    d = checkpoint.read(path)
    assert d["loads"] is not None and int(d["iset"][12]) >> 17 & 1
    assert checkpoint._encode(d) == path.read_bytes()
    h5 = tmp_path / "loaded.h5"
    checkpoint.to_hdf5(path, h5)
    back_path = tmp_path / "back.chk"
    checkpoint.from_hdf5(h5, back_path)
    assert back_path.read_bytes() == path.read_bytes()
    sim.run(steps=700, progress=False)
    back = hidem.Simulation.restart(path)
    assert back.pressure_load()["t0"] == sim.pressure_load()["t0"]
    back.run(steps=700, progress=False)
    assert np.array_equal(sim.positions, back.positions)
    assert np.array_equal(sim.velocities, back.velocities)
    assert np.array_equal(list(sim.energies().values()), list(back.energies().values()))


def test_a_scene_without_loads_has_no_section(tmp_path):
    from hidem import checkpoint
    sim = _bonded_block(nx=3, load=False)
    sim.run(steps=10, progress=False)
    assert sim.pressure_load() is None
    checkpoint.write(sim, tmp_path / "c.chk")
    d = checkpoint.read(tmp_path / "c.chk")
    assert d["loads"] is None and not (int(d["iset"][12]) >> 17 & 1)


def test_program_runs_a_loaded_scene_bit_identical(tmp_path):
    """The standalone program (its &loads group and load file) and the Python layer run
    the same loaded bonded block, breakage included, to the same bits."""
    from hidem.io.program import read_program_input, read_snapshot, run_program, \
        write_program_input
    sim = _bonded_block(P=4e7)
    nml = write_program_input(sim, tmp_path, steps=1500)
    lg = read_program_input(nml)["loads"]
    assert lg["load_file"] == "loads.bin" and lg["p0"] == 4e7
    sim.run(steps=1500, progress=False)
    assert len(sim.broken_bonds()["time"]) > 0
    res = run_program(nml, timeout=120)
    assert res.returncode == 0, res.stderr
    snap = read_snapshot(res.final)
    assert np.array_equal(snap["position"], sim.positions)
    assert np.array_equal(snap["velocity"], sim.velocities)
    e = sim.energies()
    assert snap["energies"]["external_work"] == e["external_work"] > 0


@pytest.mark.parametrize("kw,words", [
    (dict(P0=0.0), "P0 = 0"), (dict(P0=float("nan")), "P0 = nan"),
    (dict(alpha=-1.0), "alpha = -1"), (dict(beta=float("nan")), "beta = nan"),
    (dict(alpha=5e5), "must be < beta"), (dict(alpha=BETA), "must be < beta"),
    (dict(ids=[0, 99]), "99 is above 26"), (dict(ids=[-1, 0]), "-1 is below 0"),
    (dict(ids=[1, 1]), "loaded twice"), (dict(areas=[1e-6, 0.0]), "areas\\[1\\] = 0.0"),
    (dict(directions=[[0, 0, 0], [1, 0, 0]]), "directions\\[0\\]"),
    (dict(directions=[[1, 0, 0]]), "shape \\(2, 3\\)"), (dict(t0=float("inf")), "t0"),
])
def test_bad_load_refused_state_unchanged(kw, words):
    """Bad pulse values, indices, areas and directions are refused naming the value and
    the rule, before anything changes: the same run afterwards gives the same bits as
    a simulation never asked."""
    args = dict(ids=[0, 1], directions=[[1, 0, 0], [0, 1, 0]], areas=[1e-6, 1e-6],
                P0=P0, alpha=ALPHA, beta=BETA)
    args.update(kw)
    sim = _bonded_block(nx=3, load=False)
    with pytest.raises(ValueError, match=words):
        sim.add_pressure_load(**args)
    assert sim.pressure_load() is None
    sim.run(steps=50, progress=False)
    ref = _bonded_block(nx=3, load=False)
    ref.run(steps=50, progress=False)
    assert np.array_equal(sim.positions, ref.positions)


def test_core_refuses_what_python_would(tmp_path):
    """The core's own checks (the program's path): alpha >= beta and a second load."""
    sim = _bonded_block(nx=3, load=False)
    with pytest.raises(HidemError, match="alpha = .* must be < beta"):
        hidem.errors.call_core(hidem._core.hd_set_pressure_load, sim.handle,
                               np.array([1], np.int32), np.array([[1.0], [0], [0]]),
                               np.array([1e-6]), P0, BETA, ALPHA, 0.0)
    sim.add_pressure_load([0], [[1, 0, 0]], [1e-6], P0=P0, alpha=ALPHA, beta=BETA)
    with pytest.raises(HidemError, match="set already"):
        sim.add_pressure_load([1], [[1, 0, 0]], [1e-6], P0=P0, alpha=ALPHA, beta=BETA)
    assert list(sim.pressure_load()["ids"]) == [0]


def test_loads_with_sinks_refused_at_the_run():
    sim = _gas(velocities=False)
    sim.add_pressure_load([0], [[1, 0, 0]], [1e-6], P0=P0, alpha=ALPHA, beta=BETA)
    sim.add_sink(hidem.sources.Box((-1, -1, -1), (-0.5, -0.5, -0.5)))
    with pytest.raises(HidemError, match="sinks or sources"):
        sim.run(steps=1, progress=False)


def test_program_input_mid_run_refused(tmp_path):
    """Mid-run a loaded scene goes to the program through a checkpoint (the program's
    clock starts at 0): write_program_input says so."""
    from hidem.io.program import write_program_input
    sim = _gas(n=2, velocities=False)
    sim.add_pressure_load([0], [[1, 0, 0]], [1e-6], P0=P0, alpha=ALPHA, beta=BETA)
    sim.run(steps=2, progress=False)
    with pytest.raises(ValueError, match="through a checkpoint"):
        write_program_input(sim, tmp_path, steps=10)


def test_program_restarts_a_checkpoint_mid_pulse(tmp_path):
    """A Python checkpoint taken while the pulse acts, continued by the program
    (restart_file), gives the bits the Python run gives."""
    from hidem import checkpoint as hc
    from hidem.io.program import read_snapshot, run_program
    sim = _bonded_block(P=4e7)
    sim.run(steps=500, progress=False)
    ck = tmp_path / "mid.chk"
    hc.write(sim, ck)
    nml = hc.write_restart_input(ck, tmp_path / "p", 1000)
    sim.run(steps=1000, progress=False)
    res = run_program(nml, timeout=120)
    assert res.returncode == 0, res.stderr
    snap = read_snapshot(res.final)
    assert np.array_equal(snap["position"], sim.positions)
    assert np.array_equal(snap["velocity"], sim.velocities)
    assert snap["energies"]["external_work"] == sim.energies()["external_work"]
