"""Cross-validation of the standalone program hidem-run against the Python layer, and the
program bridge of hidem.io.program (input writing, running, snapshots, errors).

The program links the very same compiled core as the extension module, and
``write_program_input`` hands it the same numbers (floats in repr precision, walls as
they were added). Both run the same sequence of floating-point operations in the same
order: both call ``sim_advance`` over chunks of steps (the Python ``run`` between its
observers, the program between its outputs), whose fused kicks give the same numbers
however the steps are chunked, and the ``prepare`` at each chunk is a no-op once
prepared. So the final states must agree to the last bit; the tests allow 1e-12
(m, m/s, rad/s) only so that a failure reports a size rather than "not identical", and
print the measured differences (0.0 on every case so far).
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys

import numpy as np
import pytest

import hidem
from hidem import HidemError
from hidem.io import (program_path, read_particle_file, read_program_input,
                      read_snapshot, read_trajectory, run_program, snapshots_to_hdf5,
                      write_particle_file, write_program_input)
from hidem.io.namelist import NamelistError

TOL = 1e-12
SOFT = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=0.6,
                      friction=0.4, rolling_friction=0.02, kn=2e3)


# ---------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------

def box_scene(law="hertz", regions=1, n=216, seed=3, material=SOFT, speed=0.3,
              polygon_box=False):
    """~200 spheres with random velocities in a box whose lid moves down."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law=law, gravity=(0.0, 0.0, -9.81), regions=regions)
    m = sim.add_material(material)
    walls = hidem.walls.box((0, 0, 0), (0.08, 0.08, 0.12),
                            kind="polygon" if polygon_box else "plane")
    walls[-1].motion.velocity[:] = (0.0, 0.0, -0.5)   # the lid (+z face)
    sim.add_walls(walls)
    r = 0.004
    pos, rad = hidem.packing.lattice(n, r, origin=(0.01, 0.01, 0.01), spacing=2.2 * r)
    rad = rad * rng.uniform(0.9, 1.0, n)
    sim.add_particles(pos, rad, material=m, velocities=rng.normal(0.0, speed, (n, 3)))
    return sim


def drum_scene(law="hertz", n=162, seed=5):
    """A rotating hexagonal drum (8 polygons) around a fixed cylindrical post, with a
    second, stiffer material for half of the particles and a steel-like drum wall."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law=law, gravity=(0.0, 0.0, -9.81))
    a = sim.add_material(SOFT)
    b = sim.add_material(hidem.Material(young=2e7, poisson=0.3, density=4000.0,
                                        restitution=0.8, friction=0.3, kn=5e3))
    c = (0.05, 0.04, 0.05)
    drum = hidem.walls.hexagonal_drum(c, (0, 1, 0), 0.05, 0.08, material=b)
    sim.add_walls(drum)
    for i in range(len(drum)):
        sim.set_wall_motion(i, angular_velocity=(0.0, 4.0, 0.0))
    sim.add_wall(hidem.Cylinder(c, (0, 1, 0), 0.006, half_length=0.04, inside=False))
    r = 0.0035
    pos, rad = hidem.packing.lattice(n, r, origin=(0.027, 0.006, 0.02), spacing=2.15 * r,
                                     shape=(6, 9, 3))
    rad = rad * rng.uniform(0.85, 1.0, n)
    mats = np.where(np.arange(n) % 2 == 0, a, b)
    sim.add_particles(pos, rad, material=mats, velocities=rng.normal(0.0, 0.3, (n, 3)),
                      angular_velocities=rng.normal(0.0, 20.0, (n, 3)))
    return sim


def compare(sim, snap) -> dict:
    """Max abs differences between the simulation's state and a program snapshot."""
    s = sim.snapshot()
    d = {k: float(np.max(np.abs(s[k] - snap[k])))
         for k in ("position", "velocity", "angular_velocity", "radius")}
    assert np.array_equal(s["id"], snap["id"])
    assert snap["step"] == sim.step
    d["time"] = abs(sim.time - snap["time"])
    e = sim.energies()
    # the snapshot holds the ledger's first ten entries (the features' ones: checkpoint)
    d["energies"] = max(abs(e[k] - snap["energies"][k]) for k in snap["energies"])
    wf = [np.max(np.abs(sim.wall_state(i)["force"] - w["force"])) for i, w in
          enumerate(snap["walls"])]
    wt = [np.max(np.abs(sim.wall_state(i)["translation"] - w["translation"])) for i, w in
          enumerate(snap["walls"])]
    wa = [abs(sim.wall_state(i)["angle"] - w["angle"]) for i, w in enumerate(snap["walls"])]
    d["wall_force"] = float(max(wf, default=0.0))
    d["wall_motion"] = float(max(wt + wa, default=0.0))
    return d


def cross_validate(sim, tmp_path, steps, **kw):
    nml = write_program_input(sim, tmp_path, steps=steps, **kw)
    sim.run(steps=steps, progress=False)
    res = run_program(nml, timeout=120)
    d = compare(sim, read_snapshot(res.final))
    print("max |python - program|:", {k: f"{v:.3g}" for k, v in d.items()})
    for k in ("position", "velocity", "angular_velocity", "radius", "time"):
        assert d[k] < TOL, (k, d)
    # forces and energies are sums of larger numbers: relative to their size
    scale_e = max(abs(v) for v in sim.energies().values()) + 1e-30
    assert d["energies"] <= TOL * scale_e, d
    assert d["wall_force"] <= 1e-9, d
    assert d["wall_motion"] < TOL, d
    return d, res


# ---------------------------------------------------------------------------------------
# cross-validation
# ---------------------------------------------------------------------------------------

def test_program_is_installed():
    p = program_path()
    assert p.is_file() and os.access(p, os.X_OK)


def test_hertz_box_with_moving_wall(tmp_path):
    sim = box_scene("hertz")
    # long enough for the lid (0.5 m/s) to come down onto the spheres
    d, _ = cross_validate(sim, tmp_path, max(500, int(0.12 / sim.dt)))
    c = sim.counts()
    e = sim.energies()
    # the scene did something: contacts, friction and the lid's work
    assert c["pair_contacts"] > 0 and e["friction"] > 0 and e["damping"] > 0
    assert abs(e["boundary_work"]) > 0 or any(
        np.any(sim.wall_state(i)["force"] != 0) for i in range(sim.n_walls))


def test_linear_box(tmp_path):
    sim = box_scene("linear")
    cross_validate(sim, tmp_path, 500)
    assert sim.energies()["friction"] > 0


def test_drum_polygons_and_cylinder(tmp_path):
    sim = drum_scene("hertz")
    d, _ = cross_validate(sim, tmp_path, 2000)
    # the drum turned and touched the particles
    assert sim.wall_state(0)["angle"] > 0
    assert any(np.any(sim.wall_state(i)["force"] != 0) for i in range(sim.n_walls))


def test_drum_linear(tmp_path):
    cross_validate(drum_scene("linear"), tmp_path, 400)


def test_division_regions(tmp_path):
    sim = box_scene("hertz", regions=(2, 2, 2))
    cross_validate(sim, tmp_path, 500)
    assert tuple(sim.regions) == (2, 2, 2)
    assert "regions = 2, 2, 2" in (tmp_path / "run.nml").read_text()


def test_polygon_box_and_fixed_particles_and_central_gravity(tmp_path):
    s = box_scene("hertz").snapshot()
    fixed = np.zeros(len(s["id"]), bool)   # a few prescribed particles
    fixed[:5] = True
    sim2 = hidem.Simulation(law="hertz", gravity=(0, 0, -9.81))
    sim2.add_material(SOFT)
    walls = hidem.walls.box((0, 0, 0), (0.08, 0.08, 0.12), kind="polygon")
    walls[-1].motion.velocity[:] = (0.0, 0.0, -0.5)
    sim2.add_walls(walls)
    sim2.set_central_gravity(center=(0.04, 0.04, -1.0), mu=5.0)
    vel = s["velocity"].copy()
    vel[fixed] = (0.0, 0.02, 0.0)      # a slow prescribed drift, clear of the walls
    sim2.add_particles(s["position"], s["radius"], velocities=vel, fixed=fixed)
    cross_validate(sim2, tmp_path, 400)
    assert sim2.settings()["central"]["enabled"]
    assert np.array_equal(sim2.velocities[fixed], vel[fixed])


def test_sphere_walls_and_central_gravity(tmp_path):
    """A turning spherical container with a planet's core inside, central gravity."""
    if not hasattr(hidem.walls, "Sphere"):
        pytest.skip("this hidem has no sphere walls")
    rng = np.random.default_rng(11)
    c = np.array([0.05, 0.05, 0.05])
    sim = hidem.Simulation(law="hertz")
    sim.add_material(SOFT)
    sim.add_wall(hidem.walls.Sphere(c, 0.045, inside=True, angular_velocity=(0, 0, 5.0)))
    sim.add_wall(hidem.walls.Sphere(c, 0.01, inside=False))
    sim.set_central_gravity(center=c, mu=2e-3)
    r = 0.0035
    pos, rad = hidem.packing.lattice(343, r, origin=c - 0.028, spacing=2.3 * r)
    d = np.linalg.norm(pos - c, axis=1)
    keep = (d > 0.01 + 1.2 * r) & (d < 0.045 - 1.2 * r)
    sim.add_particles(pos[keep], rad[keep], velocities=rng.normal(0, 0.2, (keep.sum(), 3)))
    assert sim.n > 150
    # the walls take forces during the run (an observer: the run's bits do not depend on
    # how it is chunked, tests/test_motion.py)
    touched = []
    sim.attach(lambda s: touched.append(any(np.any(s.wall_state(i)["force"] != 0)
                                            for i in range(2))), every=50)
    cross_validate(sim, tmp_path, 2000)
    assert "kind = 'sphere'" in (tmp_path / "run.nml").read_text()
    assert any(touched)


def test_snapshot_series_matches_python_frames(tmp_path):
    sim = drum_scene("hertz")
    nml = write_program_input(sim, tmp_path, steps=300, output_every=100)
    seen = {}
    sim.attach(lambda s: seen.__setitem__(s.step, (s.snapshot(),
               [s.wall_state(i) for i in range(s.n_walls)])), every=100)
    seen[0] = (sim.snapshot(), [sim.wall_state(i) for i in range(sim.n_walls)])
    sim.run(steps=300, progress=False)
    res = run_program(nml)
    assert [read_snapshot(p)["step"] for p in res.snapshots] == [0, 100, 200, 300]
    for p in res.snapshots:
        sn = read_snapshot(p)
        ref = seen[sn["step"]][0]
        for k in ("position", "velocity", "angular_velocity"):
            assert np.max(np.abs(sn[k] - ref[k])) < TOL
    # the series as one trajectory, with materials and wall geometry from the input
    h5 = snapshots_to_hdf5(res.snapshots + [res.final], tmp_path / "run.h5")
    tr = read_trajectory(h5)
    assert list(tr["step"]) == [0, 100, 200, 300]           # the final one is not repeated
    assert np.array_equal(tr["material"], sim.material_indices)
    assert (tmp_path / "run.xmf").is_file()
    off = tr["walls"]["vertex_offset"]
    worst = 0.0
    for k, step in enumerate(tr["step"]):
        states = seen[int(step)][1]
        for w in range(8):   # the polygons: the geometry rebuilt from angle/translation
            v = tr["walls"]["vertices"][k][off[w]:off[w + 1]]
            worst = max(worst, float(np.max(np.abs(v - states[w]["vertices"]))))
        assert np.allclose(tr["walls"]["point"][k][8], states[8]["point"], atol=1e-12)
    print("wall vertices rebuilt from the snapshots: max error", worst, "m")
    assert worst < 1e-12


def test_continuation_mid_run_without_history_is_exact(tmp_path):
    """Written mid-run, the program starts without contact history and recomputes the
    forces at whole-step velocities; with frictionless elastic contacts (no history, no
    velocity-dependent force) that changes nothing, and the continuation is exact."""
    mat = hidem.Material(young=5e6, density=2500.0, restitution=1.0, friction=0.0)
    sim = box_scene("hertz", material=mat)
    sim.run(steps=300, progress=False)
    assert sim.counts()["pair_contacts"] > 0          # contacts in progress
    assert sim.wall_state(5)["translation"][2] < 0    # the lid has moved
    nml = write_program_input(sim, tmp_path, steps=300)
    text = nml.read_text()
    assert "initial_overlap = 0.5" in text            # raised to max_overlap mid-run
    sim.run(steps=300, progress=False)
    snap = read_snapshot(run_program(nml).final)
    s = sim.snapshot()
    for k in ("position", "velocity"):
        assert np.max(np.abs(s[k] - snap[k])) < TOL, k
    assert snap["step"] == 300                        # the program's clock restarts


def test_input_round_trip_is_exact(tmp_path):
    sim = drum_scene("hertz")
    nml = write_program_input(sim, tmp_path, steps=7, output_every=3, prefix="out/s")
    inp = read_program_input(nml)
    st = sim.settings()
    run = inp["run"]
    assert run["dt"] == st["dt"] and run["skin"] == st["skin"]
    assert run["nsteps"] == 7 and run["output_every"] == 3
    assert run["law"] == "hertz" and list(run["regions"]) == [1, 1, 1]
    assert np.array_equal(run["gravity"], st["gravity"])
    assert run["nmaterials"] == 2 and len(inp["materials"]) == 2
    for m, got in zip(sim.materials, inp["materials"]):
        assert got == {"young": m.young, "poisson": m.poisson, "density": m.density,
                       "restitution": m.restitution, "friction": m.friction,
                       "rolling_friction": m.rolling_friction, "kn": m.kn,
                       "kt_ratio": m.kt_ratio}
    assert len(inp["walls"]) == sim.n_walls
    for i, w in enumerate(inp["walls"]):
        ws = sim.wall_state(i)
        assert w["kind"] == ws["kind"]
        assert np.array_equal(w["angular_velocity"], ws["angular_velocity"])
        assert np.array_equal(w["center"], ws["center"])
        if ws["kind"] == "polygon":
            assert np.array_equal(w["vertices"], ws["vertices"])
            assert w["wall_material"] == 1
        else:
            assert w["wall_radius"] == ws["radius"] and not w["inside"]
            assert w["wall_material"] == -1
    part = read_particle_file(tmp_path / "particles.bin")
    s = sim.snapshot()
    for k in ("position", "velocity", "angular_velocity", "radius", "material", "id"):
        assert np.array_equal(part[k], s[k]), k
    # the prefix with a folder: the program writes there
    (tmp_path / "out").mkdir()
    res = run_program(nml)
    assert res.final == tmp_path / "out" / "s_final.bin" and res.final.is_file()
    assert [p.name for p in res.snapshots] == ["s_0000000000.bin", "s_0000000003.bin",
                                               "s_0000000006.bin"]


# ---------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------

def _small_input(tmp_path, **run_overrides):
    sim = box_scene("hertz", n=27)
    nml = write_program_input(sim, tmp_path, steps=5)
    text = nml.read_text()
    for key, value in run_overrides.items():
        lines = [ln for ln in text.splitlines() if not ln.strip().startswith(key + " =")]
        i = lines.index("&run")
        lines.insert(i + 1, f"  {key} = {value}")
        text = "\n".join(lines) + "\n"
    nml.write_text(text)
    return nml


def test_bad_law_gives_clear_error(tmp_path):
    nml = _small_input(tmp_path, law="'springy'")
    with pytest.raises(HidemError, match=r"&run: law = 'springy' must be one of 'linear', "
                                         r"'hertz'"):
        run_program(nml)


def test_bad_value_type_gives_clear_error(tmp_path):
    nml = _small_input(tmp_path, nsteps="'many'")
    with pytest.raises(HidemError, match=r"&run: nsteps = 'many' must be an integer") as exc:
        run_program(nml)
    assert exc.value.returncode == 1
    with pytest.raises(NamelistError, match=r"nsteps = 'many' must be an integer"):
        read_program_input(nml)


def test_unknown_key_gives_clear_error(tmp_path):
    nml = _small_input(tmp_path, time_step="1e-5")
    with pytest.raises(HidemError, match=r"&run: time_step is not a key of &run"):
        run_program(nml)
    with pytest.raises(NamelistError, match=r"'time_step' is not a variable"):
        read_program_input(nml)


def test_bad_physical_value_gives_clear_error(tmp_path):
    nml = _small_input(tmp_path, dt="-1.0")
    with pytest.raises(HidemError, match=r"&run: dt = -1\.0+ must be > 0"):
        run_program(nml)
    nml = _small_input(tmp_path, dt="1.0")
    with pytest.raises(HidemError, match=r"above the critical step"):
        run_program(nml)


def test_truncated_particle_file_is_refused(tmp_path):
    nml = _small_input(tmp_path)
    pf = tmp_path / "particles.bin"
    data = pf.read_bytes()
    pf.write_bytes(data[:len(data) - 10])
    with pytest.raises(HidemError, match=r"particles.bin is truncated"):
        run_program(nml)
    with pytest.raises(HidemError, match=r"truncated"):
        read_particle_file(pf)
    pf.write_bytes(b"NOTHIDEM" + data[8:])
    with pytest.raises(HidemError, match=r"is not a hidem particle file"):
        run_program(nml)
    pf.unlink()
    with pytest.raises(HidemError, match=r"cannot open the particle file"):
        run_program(nml)


def test_bad_snapshots_are_refused(tmp_path):
    nml = _small_input(tmp_path)
    final = run_program(nml).final
    data = final.read_bytes()
    bad = tmp_path / "bad.bin"
    bad.write_bytes(data[:-8])
    with pytest.raises(HidemError, match=r"truncated"):
        read_snapshot(bad)
    bad.write_bytes(data + b"\0")
    with pytest.raises(HidemError, match=r"trailing data"):
        read_snapshot(bad)
    bad.write_bytes(b"HIDEMP01" + data[8:])
    with pytest.raises(HidemError, match=r"not a hidem snapshot"):
        read_snapshot(bad)
    bad.write_bytes(data[:8] + struct.pack("<i", 3) + data[12:])
    with pytest.raises(HidemError, match=r"version 3 is not supported"):
        read_snapshot(bad)


def test_timeout_kills_the_program(tmp_path):
    sim = box_scene("hertz", n=27)
    sim.set_wall_motion(5, velocity=(0.0, 0.0, 0.0))   # a lid at rest: runs for ever
    nml = write_program_input(sim, tmp_path, steps=10 ** 9)
    with pytest.raises(HidemError, match=r"did not finish within timeout"):
        run_program(nml, timeout=0.5)


def test_write_program_input_refuses_bad_arguments(tmp_path):
    sim = box_scene("hertz", n=8)
    for kw, msg in (({"steps": -1}, "steps"), ({"steps": 1.5}, "steps"),
                    ({"steps": 3, "output_every": -2}, "output_every"),
                    ({"steps": 3, "prefix": ""}, "prefix")):
        with pytest.raises(ValueError, match=msg):
            write_program_input(sim, tmp_path, **kw)
    empty = hidem.Simulation()
    empty.add_material(SOFT)
    with pytest.raises(ValueError, match="no particles"):
        write_program_input(empty, tmp_path, steps=1)
    with pytest.raises(ValueError, match="Simulation"):
        write_program_input({"position": np.zeros((1, 3))}, tmp_path, steps=1)


def test_particle_file_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n = 11
    a = {"position": rng.normal(size=(n, 3)), "velocity": rng.normal(size=(n, 3)),
         "angular_velocity": rng.normal(size=(n, 3)), "radius": rng.uniform(1, 2, n),
         "material": rng.integers(0, 3, n).astype(np.int32),
         "fixed": rng.integers(0, 2, n).astype(bool), "id": rng.permutation(n).astype(np.int32)}
    p = write_particle_file(tmp_path / "p.bin", a["position"], a["radius"], a["velocity"],
                            a["angular_velocity"], a["material"], a["fixed"], a["id"])
    assert p.stat().st_size == 12 + n * (72 + 8 + 12)
    b = read_particle_file(p)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    with pytest.raises(ValueError, match="non-finite"):
        write_particle_file(tmp_path / "q.bin", np.full((2, 3), np.nan), [1.0, 1.0])


def test_hand_written_namelist_syntax(tmp_path):
    nml = tmp_path / "hand.nml"
    nml.write_text("""
This line is ignored, as is the next group.
&other x = 1 /
&run  ! the run
   law = "linear", dt = 1.5d-4, nsteps = 10
   gravity(3) = -9.81, regions = 3*2, check_dt = F, central = .TRUE.
   nmaterials = 2, nwalls = 1, particle_file = 'my ''odd'' file.bin', skin = 1e-4
/
&material young = 2e7 /
&material friction = 0.0, kn = 3e3 /
&wall kind = 'polygon', nv = 3, vertices = 0,0,0, 1,0,0, 0,1,0
      vertices(3, 2) = 0.5, wall_material = 0 /
""")
    inp = read_program_input(nml)
    run = inp["run"]
    assert run["law"] == "linear" and run["dt"] == 1.5e-4 and run["nsteps"] == 10
    assert list(run["gravity"]) == [0.0, 0.0, -9.81]
    assert list(run["regions"]) == [2, 2, 2]
    assert run["check_dt"] is False and run["central"] is True
    assert run["particle_file"] == "my 'odd' file.bin"
    assert run["skin"] == 1e-4 and run["output_prefix"] == "snap"       # a default
    assert inp["materials"][0]["young"] == 2e7 and inp["materials"][0]["friction"] == 0.5
    assert inp["materials"][1]["friction"] == 0.0 and inp["materials"][1]["young"] == 1e7
    w = inp["walls"][0]
    assert w["vertices"].tolist() == [[0, 0, 0], [1, 0, 0.5], [0, 1, 0]]
    assert w["wall_material"] == 0
    nml.write_text("&run restart_file = 'ck.bin', nsteps = 5 /\n")   # a restart: &run only
    inp = read_program_input(nml)
    assert inp["restart"] and inp["run"]["restart_file"] == "ck.bin" and not inp["walls"]
    nml.write_text("&run nmaterials = 2, dt = 1e-5, skin = 1e-4 /\n&material /\n")
    with pytest.raises(NamelistError, match="&material group is missing"):
        read_program_input(nml)
    nml.write_text("&run dt = 1.0\n")
    with pytest.raises(NamelistError, match="not closed"):
        read_program_input(nml)


# ---------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------

def test_cli_run_and_convert(tmp_path, capsys):
    from hidem.cli import main
    sim = box_scene("hertz", n=64)
    nml = write_program_input(sim, tmp_path, steps=60, output_every=20)
    assert main(["run", str(nml)]) == 0
    out = capsys.readouterr().out
    assert "hidem-run: done, step 60" in out and "final snapshot" in out
    snaps = sorted(str(p) for p in tmp_path.glob("snap_0*.bin"))
    assert len(snaps) == 4
    h5 = tmp_path / "conv.h5"
    assert main(["convert", *snaps, "-o", str(h5)]) == 0
    tr = read_trajectory(h5)
    assert list(tr["step"]) == [0, 20, 40, 60]
    assert main(["convert", str(tmp_path / "snap_0*.bin"), "-o", str(h5), "--no-input"]) == 0
    tr = read_trajectory(h5)
    assert "material" not in tr and "point" not in tr["walls"]
    assert main(["info", str(snaps[-1])]) == 0
    assert main(["info", str(nml)]) == 0
    capsys.readouterr()
    bad = _small_input(tmp_path / "bad", law="'springy'")
    assert main(["run", str(bad)]) == 1
    assert "must be one of" in capsys.readouterr().err


def test_console_script_entry_point(tmp_path):
    """``python -m hidem.cli`` (what the console script calls) runs in a fresh process."""
    r = subprocess.run([sys.executable, "-m", "hidem.cli", "--help"], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0
    for cmd in ("run", "convert", "render", "info", "xdmf"):
        assert cmd in r.stdout


def test_particle_file_of_many_pieces(tmp_path):
    """The program reads its particle file and writes its snapshots in pieces of 65536
    particles (hidem_program_io: no second copy of the particles in memory). A scene of
    more than one piece, given in a scattered order, must come back in the file's order
    and equal the Python run to the last bit."""
    rng = np.random.default_rng(11)
    n = 70_000                                  # two pieces
    r = 0.001
    pos, rad = hidem.packing.lattice(n, r, spacing=2.05 * r)
    order = rng.permutation(n)
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -9.81))
    sim.add_material(SOFT)
    lo = pos.min(axis=0) - r
    sim.add_walls(hidem.walls.box(lo, pos.max(axis=0) + 3 * r))
    sim.add_particles(pos[order], rad[order] * rng.uniform(0.95, 1.0, n),
                      velocities=rng.normal(0.0, 0.05, (n, 3)), ids=np.arange(n) + 7)
    cross_validate(sim, tmp_path, 20)          # also compares the ids, particle by particle
    np.testing.assert_array_equal(sim.ids, np.arange(n) + 7)


def test_progress_lines_on_stderr_and_the_same_bits(tmp_path, monkeypatch):
    """hidem-run prints progress lines (step, share done, time, Cundall number, ETA) to
    stderr every HIDEM_PROGRESS seconds, in sim_advance calls cut to that interval: the
    final state is bit for bit that of a run in one call (HIDEM_PROGRESS=0, no lines)."""
    sim = box_scene("hertz", n=64)
    runs = {}
    for every in ("0", "1e-6"):
        d = tmp_path / f"p{every}"
        nml = write_program_input(sim, d, steps=3000)
        monkeypatch.setenv("HIDEM_PROGRESS", every)
        runs[every] = run_program(nml, timeout=120)
    assert "hidem-run: step" not in runs["0"].stderr
    lines = [x for x in runs["1e-6"].stderr.splitlines() if x.startswith("hidem-run: step")]
    assert len(lines) >= 10, runs["1e-6"].stderr[-2000:]
    pat = (r"hidem-run: step (\d+) \((\d+) of this run, +([\d.]+) %\), t = +([\d.E+-]+) s, "
           r"Cundall number +([\d.E+-]+), ETA (\d+) s")
    import re
    steps = []
    for x in lines:
        m = re.fullmatch(pat, x)
        assert m, x
        step, done, pct, t = int(m[1]), int(m[2]), float(m[3]), float(m[4])
        assert step == done and 0 < done < 3000
        assert pct == pytest.approx(100.0 * done / 3000, abs=0.06)
        assert t == pytest.approx(done * sim.dt, rel=1e-4)
        assert float(m[5]) > 0
        steps.append(step)
    assert steps == sorted(steps) and len(set(steps)) == len(steps)
    a, b = read_snapshot(runs["0"].final), read_snapshot(runs["1e-6"].final)
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(a[k], b[k]), k
    # a bad value is refused before the run
    monkeypatch.setenv("HIDEM_PROGRESS", "soon")
    with pytest.raises(HidemError, match='HIDEM_PROGRESS = "soon" must be a number'):
        run_program(write_program_input(sim, tmp_path / "bad", steps=10), timeout=60)
