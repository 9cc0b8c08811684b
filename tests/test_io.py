"""Tests of hidem.io: HDF5 trajectories, XDMF, PNG rendering, and the CLI around them."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

import hidem
from hidem import HidemError
from hidem.io import (TrajectoryWriter, read_frame, read_trajectory, render_frame,
                      trajectory_frame, trajectory_info, validate_xdmf, write_xdmf)

SOFT = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=0.6,
                      friction=0.4, kn=2e3)


def scene(n=64, seed=1, drum=True):
    """Spheres with random velocities in a slowly turning hexagonal drum (8 polygons)
    with a cylindrical post and a floor plane below it: every wall kind."""
    rng = np.random.default_rng(seed)
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -9.81))
    m = sim.add_material(SOFT)
    sim.add_material(hidem.Material(young=1e7, density=3000.0))
    c = (0.05, 0.04, 0.05)
    if drum:
        d = hidem.walls.hexagonal_drum(c, (0, 1, 0), 0.05, 0.08)
        sim.add_walls(d)
        for i in range(len(d)):
            sim.set_wall_motion(i, angular_velocity=(0.0, 2.0, 0.0))
        sim.add_wall(hidem.Cylinder(c, (0, 1, 0), 0.006, half_length=0.04, inside=False))
        sim.add_wall(hidem.Plane((0, 0, -0.01), (0, 0, 1)))
    r = 0.0035
    pos, rad = hidem.packing.lattice(n, r, origin=(0.027, 0.006, 0.02), spacing=2.15 * r,
                                     shape=(6, 9, 3))
    mats = (np.arange(n) % 2).astype(int)
    sim.add_particles(pos, rad, material=mats, velocities=rng.normal(0.0, 0.3, (n, 3)))
    return sim


def record(sim, every):
    """Keep (snapshot, energies, forces, walls) at every ``every`` steps."""
    seen = {}

    def grab(s):
        seen[s.step] = (s.snapshot(), s.energies(), s.forces,
                        [s.wall_state(i) for i in range(s.n_walls)])
    sim.attach(grab, every=every)
    return seen


# ---------------------------------------------------------------------------------------
# HDF5
# ---------------------------------------------------------------------------------------

def test_round_trip_values_and_layout(tmp_path):
    sim = scene()
    h5 = tmp_path / "t.h5"
    w = sim.output(h5, every=40, fields=("position", "velocity"))
    assert w.observer is not None
    seen = record(sim, 40)
    sim.run(steps=200, progress=False)
    w.close()
    w.close()                                   # idempotent
    tr = read_trajectory(h5)
    assert list(tr["step"]) == [0, 40, 80, 120, 160, 200]
    assert tr["position"].shape == (6, sim.n, 3)
    for k, step in enumerate(tr["step"][1:], start=1):
        snap, en, _, walls = seen[int(step)]
        assert np.array_equal(tr["position"][k], snap["position"])
        assert np.array_equal(tr["velocity"][k], snap["velocity"])
        assert tr["time"][k] == snap["time"]
        for name, v in en.items():
            assert tr["energies"][name][k] == v
        for i, ws in enumerate(walls):
            assert tr["walls"]["angle"][k][i] == ws["angle"]
            assert np.array_equal(tr["walls"]["force"][k][i], ws["force"])
            assert np.array_equal(tr["walls"]["point"][k][i], ws["point"])
        off = tr["walls"]["vertex_offset"]
        for i in range(8):
            assert np.array_equal(tr["walls"]["vertices"][k][off[i]:off[i + 1]],
                                  walls[i]["vertices"])
    assert np.array_equal(tr["radius"], sim.radii)
    assert np.array_equal(tr["id"], sim.ids)
    assert np.array_equal(tr["material"], sim.material_indices)
    assert tr["parameters"]["law"] == "hertz" and tr["parameters"]["dt"] == sim.dt
    # only the fields asked for exist; the layout is H5MD-like with units
    with h5py.File(h5, "r") as f:
        part = f["particles/all"]
        assert set(part) == {"box", "position", "velocity", "radius", "mass", "id",
                             "species"}
        assert "angular_velocity" not in part and "force" not in part and "contacts" not in f
        assert part["position/value"].attrs["unit"] == "m"
        assert part["velocity/value"].attrs["unit"] == "m s-1"
        assert part["position/time"].attrs["unit"] == "s"
        assert part["radius"].attrs["unit"] == "m"
        assert part["position/value"].maxshape == (None, sim.n, 3)
        assert part["position/value"].chunks[1:] == (sim.n, 3)
        assert f.attrs["hidem_format_version"] == 2
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == b"hidem"
        # one clock for every element (hard links)
        assert part["velocity/step"] == part["position/step"]
        assert f["observables/energies/kinetic/step"] == part["position/step"]
        assert f["observables/energies/kinetic/value"].attrs["unit"] == "J"
        assert f["walls/angle/value"].attrs["unit"] == "rad"
        assert [k.decode() for k in f["walls/kind"][()]] == ["polygon"] * 8 + \
            ["cylinder", "plane"]


def test_frame_zero_is_prepared(tmp_path):
    """The frame written by output() before the run holds the forces and energies of the
    initial state (the writer prepares the simulation at step 0)."""
    sim = scene(drum=False)
    zmin = float(np.min(sim.positions[:, 2] - sim.radii))
    sim.add_wall(hidem.Plane((0, 0, zmin + 1e-5), (0, 0, 1)))  # the bottom layer touches it
    w = sim.output(tmp_path / "z.h5", every=10, fields=("force",), contact_forces=True)
    w.close()
    fr = read_frame(tmp_path / "z.h5", 0)
    assert fr["step"] == 0
    assert np.any(fr["force"] != 0)
    assert len(fr["contacts"]["i"]) > 0
    assert fr["energies"]["reference"] != 0


def test_force_torque_contacts(tmp_path):
    sim = scene()
    h5 = tmp_path / "f.h5"
    w = sim.output(h5, every=50, fields=("force", "torque"), contact_forces=True)
    sim.run(steps=200, progress=False)
    last_contacts = sim.contacts()
    forces, torques = sim.forces, sim.torques
    w.close()
    tr = read_trajectory(h5)
    assert {"position", "force", "torque"} <= set(tr) and "velocity" not in tr
    assert np.array_equal(tr["force"][-1], forces)
    assert np.array_equal(tr["torque"][-1], torques)
    c = tr["contacts"]
    assert c["offset"][0] == 0 and len(c["offset"]) == len(tr["step"]) + 1
    assert np.all(np.diff(c["offset"]) >= 0) and c["offset"][-1] == len(c["i"])
    fr = trajectory_frame(tr, -1)
    for k in ("i", "j", "force", "point"):
        assert np.array_equal(fr["contacts"][k], last_contacts[k])
    assert len(fr["contacts"]["i"]) > 0
    # read_frame gives the same frame as trajectory_frame
    fr2 = read_frame(h5, -1)
    assert fr2["step"] == fr["step"]
    assert np.array_equal(fr2["contacts"]["force"], fr["contacts"]["force"])
    assert np.array_equal(fr2["walls"][0]["vertices"], fr["walls"][0]["vertices"])


def test_flushed_frames_visible_while_open(tmp_path):
    sim = scene()
    h5 = tmp_path / "live.h5"
    w = TrajectoryWriter(h5, sim, fields=("position",))
    for k in range(3):
        sim.run(steps=10, progress=False)
        assert w.write(sim)
        # the same process, the writer still open (HDF5 wants the same locking flag)
        with h5py.File(h5, "r", locking=False) as f:
            assert f["particles/all/position/value"].shape[0] == k + 1
        assert read_trajectory(h5)["frames"] == k + 1
    # another process, with plain h5py: the writer holds no lock
    code = ("import h5py, sys; f = h5py.File(sys.argv[1], 'r'); "
            "print(f['particles/all/position/step'][()].tolist())")
    out = subprocess.run([sys.executable, "-c", code, str(h5)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[10, 20, 30]"
    w.close()
    with pytest.raises(HidemError, match="closed"):
        w.write(sim)


def test_killed_writer_leaves_readable_file(tmp_path):
    """A process killed (SIGKILL, no clean-up at all) after writing frames leaves a file
    that holds every one of them."""
    h5 = tmp_path / "killed.h5"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np, hidem
        from hidem.io import TrajectoryWriter
        sim = hidem.Simulation(gravity=(0, 0, -9.81))
        sim.add_material(hidem.Material())
        pos, r = hidem.packing.lattice(27, 0.01)
        sim.add_particles(pos, r)
        w = TrajectoryWriter({str(h5)!r}, sim, fields=("position", "velocity"))
        for k in range(5):
            sim.run(steps=3, progress=False)
            w.write(sim)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr
    tr = read_trajectory(h5)
    assert list(tr["step"]) == [3, 6, 9, 12, 15]
    assert np.all(np.isfinite(tr["position"]))
    # the XDMF can be rebuilt for it
    validate_xdmf(write_xdmf(h5))


def test_append_skips_duplicate_frames(tmp_path):
    sim = scene()
    h5 = tmp_path / "a.h5"
    w = TrajectoryWriter(h5, sim, fields=("position", "velocity"), append=True)  # creates
    w.write(sim)
    sim.run(steps=20, progress=False)
    w.write(sim)
    assert not w.write(sim)                      # the same step again: skipped
    w.close()
    # a restarted script: reopen and go on
    w = TrajectoryWriter(h5, sim, fields=("position", "velocity"), append=True)
    assert w.frames == 2
    assert not w.write(sim)                      # step 20 is stored already
    sim.run(steps=20, progress=False)
    assert w.write(sim)
    w.close()
    tr = read_trajectory(h5)
    assert list(tr["step"]) == [0, 20, 40]
    assert np.array_equal(tr["position"][-1], sim.positions)
    validate_xdmf(h5.with_suffix(".xmf"))
    with pytest.raises(ValueError, match="holds the fields"):
        TrajectoryWriter(h5, sim, fields=("position",), append=True)
    with pytest.raises(ValueError, match="contact_forces"):
        TrajectoryWriter(h5, sim, fields=("position", "velocity"), append=True,
                         contact_forces=True)
    other = scene(n=30)
    with pytest.raises(HidemError, match="holds 64 particles"):
        TrajectoryWriter(h5, other, fields=("position", "velocity"), append=True)
    # without append the file is replaced
    w = TrajectoryWriter(h5, sim, fields=("position",))
    w.close()
    assert read_trajectory(h5)["frames"] == 0


def test_particle_count_change_is_refused(tmp_path):
    sim = scene(drum=False)
    w = TrajectoryWriter(tmp_path / "n.h5", sim)
    w.write(sim)
    sim.add_particles([[0.0, 0.0, 0.2]], 0.003)
    sim.run(steps=1, progress=False)
    with pytest.raises(HidemError, match="particle count changed from 64 to 65"):
        w.write(sim)
    w.close()
    assert read_trajectory(tmp_path / "n.h5")["frames"] == 1


def test_writer_refuses_bad_arguments(tmp_path):
    sim = scene(drum=False)
    with pytest.raises(ValueError, match="field 'speed' is unknown"):
        TrajectoryWriter(tmp_path / "x.h5", sim, fields=("speed",))
    with pytest.raises(ValueError, match="Simulation or a frame dict"):
        TrajectoryWriter(tmp_path / "x.h5", [1, 2, 3])
    with pytest.raises(HidemError, match="does not exist"):
        read_trajectory(tmp_path / "missing.h5")
    (tmp_path / "plain.h5").write_bytes(b"not hdf5")
    with pytest.raises(HidemError, match="not a readable HDF5"):
        read_trajectory(tmp_path / "plain.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(HidemError, match="not a hidem trajectory"):
        read_trajectory(tmp_path / "other.h5")
    w = TrajectoryWriter(tmp_path / "x.h5", sim)
    w.write(sim)
    w.close()
    with pytest.raises(ValueError, match="frame 5 does not exist"):
        read_frame(tmp_path / "x.h5", 5)


def test_info(tmp_path):
    sim = scene()
    w = sim.output(tmp_path / "i.h5", every=25, contact_forces=True)
    sim.run(steps=50, progress=False)
    w.close()
    info = trajectory_info(tmp_path / "i.h5")
    assert info["frames"] == 3 and info["particles"] == sim.n
    assert info["fields"] == ["position", "velocity", "angular_velocity"]
    assert info["last"] == (50, sim.time)
    assert info["walls"][-2:] == ["cylinder", "plane"]
    assert info["contacts"] >= 0 and "kinetic" in info["energies"]


# ---------------------------------------------------------------------------------------
# XDMF
# ---------------------------------------------------------------------------------------

def test_xdmf_structure(tmp_path):
    sim = scene()
    h5 = tmp_path / "x.h5"
    w = sim.output(h5, every=30, fields=("position", "velocity", "force"))
    sim.run(steps=90, progress=False)
    w.close()
    xmf = tmp_path / "x.xmf"
    checked = validate_xdmf(xmf)
    n, F = sim.n, 4
    for k in range(F):
        assert (f"/xdmf/position/{k}", (n, 3)) in checked
    assert ("/particles/all/radius", (n,)) in checked
    assert ("/xdmf/connectivity", (n, 1)) in checked
    root = ET.parse(xmf).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    coll = root.find("Domain/Grid")
    assert coll.get("CollectionType") == "Temporal"
    grids = coll.findall("Grid")
    assert len(grids) == F
    tr = read_trajectory(h5)
    with h5py.File(h5, "r") as f:
        for k, g in enumerate(grids):
            assert float(g.find("Time").get("Value")) == tr["time"][k]
            topo = g.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            assert int(topo.get("NumberOfElements")) == n
            item = g.find("Geometry/DataItem")
            assert item.get("ItemType") is None and item.get("Format") == "HDF"
            assert item.text.strip() == f"x.h5:/xdmf/position/{k}"
            # the view holds frame k's positions, and is no copy of them
            view = f[f"xdmf/position/{k}"]
            assert view.is_virtual
            assert np.array_equal(view[()], tr["position"][k])
            names = {a.get("Name"): a.get("AttributeType") for a in g.findall("Attribute")}
            assert names == {"radius": "Scalar", "mass": "Scalar", "id": "Scalar",
                             "species": "Scalar", "position": "Vector",
                             "velocity": "Vector", "force": "Vector"}
    # the walls: 6 quadrilaterals and 2 hexagons cut into 6 * 2 + 2 * 4 triangles
    wx = tmp_path / "x_walls.xmf"
    checked = validate_xdmf(wx)
    assert ("/xdmf/walls/vertices/3", (6 * 4 + 2 * 6, 3)) in checked
    wg = ET.parse(wx).getroot().find("Domain/Grid").findall("Grid")
    assert len(wg) == F and wg[0].find("Topology").get("NumberOfElements") == "20"


def test_xdmf_for_a_file_without_views(tmp_path):
    """``hidem xdmf`` on a trajectory written without XDMF (or by an older hidem) adds
    the views it needs; on one that has them it only reads the file."""
    from hidem.cli import main
    sim = scene()
    h5 = tmp_path / "n.h5"
    w = sim.output(h5, every=20, xdmf=False)
    sim.run(steps=40, progress=False)
    w.close()
    with h5py.File(h5, "r") as f:
        assert "xdmf" not in f
    assert not (tmp_path / "n.xmf").exists()
    assert main(["xdmf", str(h5), "--check"]) == 0
    with h5py.File(h5, "r") as f:
        assert sorted(f["xdmf/position"], key=int) == ["0", "1", "2"]
        assert "xdmf/walls/triangles" in f and len(f["xdmf/walls/vertices"]) == 3
    before = h5.stat().st_mtime_ns
    (tmp_path / "n.xmf").unlink()
    write_xdmf(h5)
    assert h5.stat().st_mtime_ns == before
    validate_xdmf(tmp_path / "n.xmf")
    validate_xdmf(tmp_path / "n_walls.xmf")


def _meshio_series(xmf):
    """Every step of an XDMF file as meshio's TimeSeriesReader reads it."""
    meshio = pytest.importorskip("meshio")
    with meshio.xdmf.TimeSeriesReader(xmf) as r:
        points, cells = r.read_points_cells()
        steps = [r.read_data(k) for k in range(r.num_steps)]
    return points, cells, steps


def test_xdmf_read_by_meshio_at_every_step(tmp_path):
    """meshio's TimeSeriesReader reads the particles and the walls of every frame, the
    same numbers as the HDF5 trajectory (bit for bit: the views are the same bytes)."""
    sim = scene()
    h5 = tmp_path / "m.h5"
    w = sim.output(h5, every=15, fields=("position", "velocity", "angular_velocity"))
    sim.run(steps=90, progress=False)
    w.close()
    tr = read_trajectory(h5)
    F, n = tr["frames"], sim.n
    points, cells, steps = _meshio_series(tmp_path / "m.xmf")
    assert len(steps) == F == 7
    assert np.array_equal(points, tr["position"][0])
    assert cells[0].type == "vertex" and np.array_equal(cells[0].data.ravel(), np.arange(n))
    for k, (t, pdata, _) in enumerate(steps):
        assert t == tr["time"][k]
        for fld in ("position", "velocity", "angular_velocity"):
            assert np.array_equal(pdata[fld], tr[fld][k]), (k, fld)
        assert np.array_equal(pdata["radius"], tr["radius"])
        assert np.array_equal(pdata["species"], tr["material"])
    # the drum turns: its vertices differ from frame to frame, and meshio sees each
    points, cells, steps = _meshio_series(tmp_path / "m_walls.xmf")
    assert cells[0].type == "triangle" and cells[0].data.shape == (20, 3)
    verts = tr["walls"]["vertices"]
    assert not np.array_equal(verts[0], verts[-1])
    for k, (t, pdata, _) in enumerate(steps):
        assert np.array_equal(pdata["position"], verts[k])
    # every triangle lies in the plane of its polygon's vertices (a fan of a convex one)
    p = verts[0]
    area = 0.5 * np.linalg.norm(np.cross(p[cells[0].data[:, 1]] - p[cells[0].data[:, 0]],
                                         p[cells[0].data[:, 2]] - p[cells[0].data[:, 0]]),
                                axis=1)
    assert np.all(area > 0)


def test_xdmf_check_refuses_what_the_readers_refuse(tmp_path):
    """``validate_xdmf`` (``hidem xdmf --check``) refuses the layouts meshio and the Xdmf3
    readers cannot read: a HyperSlab item (the layout of earlier versions), a Polyvertex
    without connectivity, a DataItem without Format, a part of a dataset."""
    sim = scene(drum=False)
    w = TrajectoryWriter(tmp_path / "v.h5", sim)
    w.write(sim)
    w.close()
    xmf = tmp_path / "v.xmf"
    validate_xdmf(xmf)
    text = xmf.read_text()
    n = sim.n
    bad = tmp_path / "bad.xmf"
    geo = (f'<DataItem Dimensions="{n} 3" NumberType="Float" Precision="8" Format="HDF">'
           f'v.h5:/xdmf/position/0</DataItem>')
    conn = (f'<DataItem Dimensions="{n} 1" NumberType="Int" Precision="4" Format="HDF">'
            f'v.h5:/xdmf/connectivity</DataItem>')
    assert geo in text and conn in text
    slab = (f'<DataItem ItemType="HyperSlab" Type="HyperSlab" Dimensions="1 {n} 3">'
            f'<DataItem Dimensions="3 3" NumberType="Int" Format="XML">0 0 0 1 1 1 1 {n} 3'
            f'</DataItem><DataItem Dimensions="1 {n} 3" NumberType="Float" Precision="8" '
            f'Format="HDF">v.h5:/particles/all/position/value</DataItem></DataItem>')
    cases = ((text.replace(geo, slab, 1), "HyperSlab", KeyError),
             (text.replace(geo, geo.replace(' Format="HDF"', ""), 1), "no Format", KeyError),
             (text.replace(conn, "", 1), "connectivity", None),
             (text.replace(geo, geo.replace("/xdmf/position/0",
                                            "/particles/all/position/value").replace(
                                                f'"{n} 3"', f'"1 {n} 3"'), 1),
              "geometry is", None),
             (text.replace("/particles/all/radius", "/particles/all/radii", 1),
              "does not exist", KeyError),
             (text.replace('Version="3.0"', 'Version="2.0"'), "Xdmf", Exception))
    meshio = pytest.importorskip("meshio")
    for wrong, msg, meshio_error in cases:
        bad.write_text(wrong)
        with pytest.raises(ValueError, match=msg):
            validate_xdmf(bad)
        if meshio_error is not None:             # and meshio does refuse it
            with pytest.raises(meshio_error):
                with meshio.xdmf.TimeSeriesReader(bad) as r:
                    r.read_points_cells()
                    r.read_data(0)
    # a view whose source rows are gone reads as zeros in every reader: refused
    with h5py.File(tmp_path / "v.h5", "a") as f:
        f["particles/all/position/value"].resize(0, axis=0)
    with pytest.raises(ValueError, match="views rows"):
        validate_xdmf(xmf)
    # a second XDMF elsewhere references the HDF5 file relative to itself
    sim = scene(drum=False)
    w = TrajectoryWriter(tmp_path / "u.h5", sim)
    w.write(sim)
    w.close()
    sub = tmp_path / "sub"
    sub.mkdir()
    out = write_xdmf(tmp_path / "u.h5", sub / "u.xmf")
    assert "../u.h5:" in out.read_text()
    validate_xdmf(out)


#: pvpython script: for each reader, the point count and arrays of every time step
_PV_SCRIPT = """
import json, sys
from paraview import servermanager as sm
from paraview.simple import Delete, XDMFReader, Xdmf3ReaderS, Xdmf3ReaderT
out = {}
for name in ("Xdmf3ReaderS", "Xdmf3ReaderT", "XDMFReader"):
    for fn in sys.argv[1:]:
        if name == "XDMFReader":
            r = XDMFReader(FileNames=[fn])
        else:
            r = globals()[name](FileName=[fn])
        rows = []
        for t in r.TimestepValues:
            r.UpdatePipeline(t)
            d = sm.Fetch(r)
            while d.IsA("vtkMultiBlockDataSet"):
                d = d.GetBlock(0)
            pd = d.GetPointData()
            arrays = sorted(pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays()))
            pts = d.GetPoints()
            s = sum(pts.GetPoint(i)[0] for i in range(pts.GetNumberOfPoints()))
            rows.append([t, d.GetNumberOfPoints(), arrays, s])
        out[name + ":" + fn] = rows
        Delete(r)
print("PVJSON" + json.dumps(out))
"""


@pytest.mark.slow
def test_xdmf_read_by_paraview_at_every_step(tmp_path):
    """ParaView's default reader (Xdmf3ReaderS), Xdmf3ReaderT and the legacy XDMF reader
    find every particle, every array and every wall vertex at every time step, with the
    positions of the HDF5 file (sum of x, to rounding of the summation order), in a
    test scene and in the demo's output (``lottery_drum.py --quick``)."""
    import json
    import shutil
    if shutil.which("pvpython") is None or shutil.which("xvfb-run") is None:
        pytest.skip("pvpython or xvfb-run is absent (Debian: apt-get install paraview xvfb;"
                    " `make test-all` installs them when root)")
    sim = scene()
    h5 = tmp_path / "p.h5"
    w = sim.output(h5, every=30, fields=("position", "velocity", "force"))
    sim.run(steps=90, progress=False)
    w.close()
    tr = read_trajectory(h5)
    # and the demo's own files (the quick lottery drum: 150 balls, 11 frames)
    demo = tmp_path / "lottery"
    root = Path(__file__).resolve().parents[1]
    d = subprocess.run([sys.executable, str(root / "examples" / "lottery_drum.py"), "--quick",
                        "--no-png", "--out", str(demo)], capture_output=True, text=True,
                       timeout=600)
    assert d.returncode == 0, d.stdout + d.stderr
    dtr = read_trajectory(demo / "lottery.h5")
    script = tmp_path / "pv.py"
    script.write_text(_PV_SCRIPT)
    xmf, wxmf = str(tmp_path / "p.xmf"), str(tmp_path / "p_walls.xmf")
    dxmf, dwxmf = str(demo / "lottery.xmf"), str(demo / "lottery_walls.xmf")
    r = subprocess.run(["xvfb-run", "-a", "pvpython", str(script), xmf, wxmf, dxmf, dwxmf],
                       capture_output=True, text=True, timeout=600)
    line = [x for x in r.stdout.splitlines() if x.startswith("PVJSON")]
    assert r.returncode == 0 and line, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads(line[0][len("PVJSON"):])
    arrays = ["force", "id", "mass", "position", "radius", "species", "velocity"]
    nv = tr["walls"]["vertices"].shape[1]
    for reader in ("Xdmf3ReaderS", "Xdmf3ReaderT", "XDMFReader"):
        rows = res[f"{reader}:{xmf}"]
        assert [row[0] for row in rows] == list(tr["time"]), reader
        for k, (t, npts, names, sx) in enumerate(rows):
            assert npts == sim.n and names == arrays, (reader, k)
            assert sx == pytest.approx(tr["position"][k][:, 0].sum(), rel=1e-12)
        rows = res[f"{reader}:{wxmf}"]
        assert len(rows) == tr["frames"] and all(row[1] == nv for row in rows)
        for k, row in enumerate(rows):
            assert row[3] == pytest.approx(tr["walls"]["vertices"][k][:, 0].sum(), rel=1e-12)
        # every ball of the demo at every one of its time steps
        rows = res[f"{reader}:{dxmf}"]
        assert [row[0] for row in rows] == list(dtr["time"]), reader
        assert all(row[1] == dtr["radius"].size == 150 for row in rows), reader
        for k, row in enumerate(rows):
            assert row[3] == pytest.approx(dtr["position"][k][:, 0].sum(), rel=1e-12,
                                           abs=1e-12)
        rows = res[f"{reader}:{dwxmf}"]
        assert len(rows) == dtr["frames"]
        assert all(row[1] == dtr["walls"]["vertices"].shape[1] for row in rows)


# ---------------------------------------------------------------------------------------
# PNG
# ---------------------------------------------------------------------------------------

def _png_size(path: Path) -> tuple:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _ink(path: Path) -> float:
    """Fraction of pixels that are not (near) white."""
    import matplotlib.image as mpimg
    img = mpimg.imread(path)[..., :3]
    return float(np.mean(np.any(img < 0.9, axis=-1)))


def test_render_png(tmp_path):
    sim = scene()
    sim.run(steps=50, progress=False)
    p = render_frame(sim, tmp_path / "a.png", size=(640, 480))
    assert _png_size(p) == (640, 480)
    assert _ink(p) > 0.04              # the axes take 0.78 x 0.81 of the image
    for view in ("side", "top", (30.0, 45.0)):
        for color in ("speed", "id", np.linspace(0, 1, sim.n)):
            q = render_frame(sim, tmp_path / "b.png", view=view, color_by=color,
                             size=(300, 320), title="x")
            assert _png_size(q) == (300, 320) and _ink(q) > 0.02
    # walls only: an empty frame still draws the drum outline
    sphere = {"kind": "sphere", "point": np.array([0.05, 0.04, 0.05]), "radius": 0.06,
              "normal": np.array([0.0, 0.0, 1.0])}
    blank = render_frame({"position": np.zeros((0, 3)), "radius": np.zeros(0),
                          "id": np.zeros(0, int), "walls": [sim.wall_state(i)
                                                            for i in range(sim.n_walls)]
                          + [sphere]},
                         tmp_path / "w.png", size=(200, 200))
    assert _ink(blank) > 0.005
    nowalls = render_frame({"position": np.zeros((0, 3)), "radius": np.zeros(0),
                            "id": np.zeros(0, int)}, tmp_path / "e.png", size=(200, 200))
    assert _ink(nowalls) < _ink(blank)


def test_render_sources(tmp_path):
    sim = scene()
    w = sim.output(tmp_path / "r.h5", every=20)
    sim.run(steps=40, progress=False)
    w.close()
    tr = read_trajectory(tmp_path / "r.h5")
    for src in (sim.snapshot(), tr, trajectory_frame(tr, 0), read_frame(tmp_path / "r.h5"),
                tmp_path / "r.h5", str(tmp_path / "r.h5")):
        p = render_frame(src, tmp_path / "s.png", size=(200, 200), color_by="speed")
        assert _png_size(p) == (200, 200) and _ink(p) > 0.01


def test_render_true_radius_in_data_units(tmp_path):
    """One sphere of radius 0.25 m seen front on, in a scene box of 1 m (+ 2 % padding
    each side) that fills the axes' narrower side (0.78 of 400 px, the width): its disc
    covers pi (0.25 m)^2 at 312 / 1.04 pixels per metre."""
    fr = {"position": np.array([[0.5, 0.0, 0.5]]), "radius": np.array([0.25]),
          "id": np.array([0]), "step": 0, "time": 0.0,
          "walls": [{"kind": "polygon", "vertices": np.array([[0, 0, 0], [1, 0, 0],
                                                              [1, 0, 1], [0, 0, 1.0]])}]}
    p = render_frame(fr, tmp_path / "one.png", size=(400, 400), title="")
    import matplotlib.image as mpimg
    img = mpimg.imread(p)[..., :3]
    disc = int(np.sum((img[..., 2] > 0.5) & (img[..., 0] < 0.4)))   # tab10 blue face
    from hidem.io.render import AXES_BOX
    expected = np.pi * 0.25 ** 2 * (min(AXES_BOX[2], AXES_BOX[3]) * 400 / 1.04) ** 2
    assert abs(disc / expected - 1.0) < 0.03, (disc, expected)


def test_render_refuses_bad_arguments(tmp_path):
    sim = scene(drum=False)
    with pytest.raises(ValueError, match="view = 'back'"):
        render_frame(sim, tmp_path / "x.png", view="back")
    with pytest.raises(ValueError, match="color_by = 'mass'"):
        render_frame(sim, tmp_path / "x.png", color_by="mass")
    with pytest.raises(ValueError, match=r"shape \(64,\)"):
        render_frame(sim, tmp_path / "x.png", color_by=np.zeros(3))
    with pytest.raises(ValueError, match="size"):
        render_frame(sim, tmp_path / "x.png", size=(0, 10))
    with pytest.raises(ValueError, match="needs velocities"):
        render_frame({"position": np.zeros((1, 3)), "radius": np.ones(1), "id": [0]},
                     tmp_path / "x.png", color_by="speed")


def test_render_auto_view_and_axis_labels(tmp_path, monkeypatch):
    """The default view looks along a drum's (or a finite cylinder's) axis; both axes
    are labelled; a plane seen face on is not drawn (its outline would be the scene
    box: a second frame around the walls)."""
    from hidem.io import render
    sim = scene()                                # the hexagonal drum's axis is +y
    walls = [sim.wall_state(i) for i in range(sim.n_walls)]
    assert render.auto_view(walls[:8]) == (0.0, 90.0)
    right, up, toward = render.view_basis(render.auto_view(walls[:8]))
    assert np.allclose(toward, (0.0, 1.0, 0.0))
    cyl = [w for w in walls if w["kind"] == "cylinder"]
    assert render.auto_view(cyl) == (0.0, 90.0)  # the post's axis, also +y
    assert render.auto_view([]) == "front"
    box = hidem.Simulation()
    box.add_walls(hidem.box((0, 0, 0), (1, 1, 1)))   # planes: no axis
    assert render.auto_view([box.wall_state(i) for i in range(6)]) == "front"
    seen = []
    monkeypatch.setattr(render, "view_basis",
                        lambda v, _vb=render.view_basis: seen.append(v) or _vb(v))
    labels = {}
    from matplotlib.axes import Axes
    for name in ("set_xlabel", "set_ylabel"):
        monkeypatch.setattr(Axes, name, lambda self, text, *a, _n=name, **k:
                            labels.__setitem__(_n, text))
    render_frame(sim, tmp_path / "auto.png")
    assert seen[-1] == (0.0, 90.0)
    assert labels == {"set_xlabel": "-x [m]", "set_ylabel": "z [m]"}
    # a box of planes seen from the front: the planes y = 0 and y = 1 are face on
    lo, hi = np.zeros(3), np.ones(3)
    right, up, toward = render.view_basis("front")
    pl = [box.wall_state(i) for i in range(6)]
    drawn = [render._wall_lines(w, lo - 0.02, hi + 0.02, right, up, toward) for w in pl]
    face_on = [abs(abs(float(np.dot(w["normal"], toward))) - 1) < 1e-9 for w in pl]
    assert sum(face_on) == 2
    assert all((len(d) == 0) == f for d, f in zip(drawn, face_on))


def test_render_1e5_particles_is_fast(tmp_path):
    rng = np.random.default_rng(0)
    n = 100_000
    fr = {"position": rng.uniform(0, 1, (n, 3)), "radius": np.full(n, 0.003),
          "id": np.arange(n), "material": rng.integers(0, 4, n),
          "velocity": rng.normal(size=(n, 3)), "step": 1, "time": 0.5,
          "walls": [{"kind": "plane", "point": np.zeros(3), "normal": np.array([0, 0, 1.0])},
                    {"kind": "cylinder", "point": np.full(3, 0.5),
                     "normal": np.array([0, 0, 1.0]), "radius": 0.5, "half_length": 0.0}]}
    t = time.perf_counter()
    p = render_frame(fr, tmp_path / "big.png", view=(30, 45), color_by="speed")
    dt = time.perf_counter() - t
    assert _png_size(p) == (800, 800) and _ink(p) > 0.2
    assert dt < 30, f"rendering 1e5 spheres took {dt:.1f} s"


# ---------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------

def test_cli_render_info_xdmf(tmp_path, capsys):
    from hidem.cli import SUBCOMMANDS, build_parser, main, register
    sim = scene()
    w = sim.output(tmp_path / "c.h5", every=20)
    sim.run(steps=40, progress=False)
    w.close()
    png = tmp_path / "c.png"
    assert main(["render", str(tmp_path / "c.h5"), "--frame", "-1", "-o", str(png),
                 "--size", "320x240", "--view", "20,-60", "--color-by", "speed"]) == 0
    assert _png_size(png) == (320, 240)
    assert main(["info", str(tmp_path / "c.h5")]) == 0
    out = capsys.readouterr().out
    assert "frames     3" in out and f"particles  {sim.n}" in out
    assert main(["info", "--json", str(tmp_path / "c.h5")]) == 0
    assert '"frames": 3' in capsys.readouterr().out
    (tmp_path / "c.xmf").unlink()
    assert main(["xdmf", str(tmp_path / "c.h5"), "--check"]) == 0
    assert (tmp_path / "c.xmf").is_file()
    assert main(["render", str(tmp_path / "c.h5"), "--frame", "9", "-o", str(png)]) == 1
    assert "frame 9 does not exist" in capsys.readouterr().err
    # subcommands registered from elsewhere
    calls = []
    register("hello", lambda p: p.add_argument("--who", default="x"),
             lambda a: calls.append(a.who) or 0, "say hello")
    try:
        assert main(["hello", "--who", "dem"]) == 0 and calls == ["dem"]
        assert "hello" in build_parser().format_help()
    finally:
        SUBCOMMANDS.pop("hello")
    with pytest.raises(ValueError, match="lower-case word"):
        register("Bad Name", lambda p: None, lambda a: 0)


def test_interval_output_one_frame_per_interval(tmp_path):
    """A long run whose dt does not divide the interval: one frame per interval, on the
    step nearest each multiple k * interval (the old rule wrote a second frame on the
    step after about half of them)."""
    sim = hidem.Simulation(law="hertz", dt=1.3e-5, gravity=(0.0, 0.0, -9.81))
    m = sim.add_material(SOFT)
    sim.add_particles([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]], [1e-3, 1e-3], material=m)
    interval = 1e-3                          # 76.92... steps
    seen = []
    sim.attach(lambda s: seen.append(s.step), interval=interval)
    w = sim.output(tmp_path / "iv.h5", interval=interval, fields=("position",))
    steps = 20000
    sim.run(steps=steps, progress=False, chunk=997)
    w.close()
    ratio = interval / 1.3e-5
    kmax = int(steps / ratio + 0.5)          # the last multiple whose nearest step is run
    expected = [int(round(k * ratio)) for k in range(1, kmax + 1)]
    expected = [e for e in expected if e <= steps]
    assert seen == expected
    assert len(seen) == 260                  # 20000 * 1.3e-5 s / 1e-3 s
    tr = read_trajectory(tmp_path / "iv.h5")
    assert list(tr["step"]) == [0] + expected
    assert np.all(np.diff(tr["step"]) >= 76)


def test_progress_is_plain_lines_off_a_terminal(tmp_path, capfd, monkeypatch):
    """Off a terminal ``run`` reports its progress as whole lines (no carriage returns):
    one per interval, with the steps, simulated time and Cundall number."""
    from hidem import _progress
    monkeypatch.setattr(_progress, "PLAIN_INTERVAL", 0.0)
    sim = scene(n=27, drum=False)
    sim.run(steps=400, progress=True, chunk=50)
    err = capfd.readouterr().err
    assert "\r" not in err
    lines = [x for x in err.splitlines() if x.startswith("hidem run: step")]
    assert len(lines) == 7, err                  # after each chunk but the last
    assert lines[0].startswith("hidem run: step 50/400 (12.5 %), t=")
    assert "Cundall=" in lines[0] and lines[0].endswith(" s")


def test_docs_command_prints_the_shipped_formats(capsys):
    """The command-line help names documents that the installation holds."""
    from hidem.cli import main
    assert main(["docs"]) == 0
    listing = capsys.readouterr().out
    assert "formats" in listing and "checkpoint" in listing
    assert main(["docs", "formats"]) == 0
    text = capsys.readouterr().out
    assert "## HDF5 trajectory" in text and "## XDMF" in text
    assert main(["docs", "checkpoint", "--path"]) == 0
    assert Path(capsys.readouterr().out.strip()).is_file()


def test_import_in_the_source_root_says_what_to_do():
    """``python -c "import hidem"`` in the repository root imports the source folder,
    which has no compiled core: a message says why and what to do (no circular-import
    traceback)."""
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", "import hidem"], cwd=root,
                       capture_output=True, text=True, timeout=60)
    if r.returncode == 0:                        # an editable install: it just works
        return
    assert "this is hidem's source folder" in r.stderr and "circular" not in r.stderr, \
        r.stderr


def test_output_by_interval_and_close_with_simulation(tmp_path):
    sim = scene(drum=False)
    dt = sim.dt
    w = sim.output(tmp_path / "iv.h5", interval=25 * dt)
    sim.run(steps=100, progress=False)
    sim.close()                               # closes (and detaches) its writers
    assert w.closed and w.frames == 5
    tr = read_trajectory(tmp_path / "iv.h5")
    assert list(tr["step"]) == [0, 25, 50, 75, 100]
    validate_xdmf(tmp_path / "iv.xmf")
    # a writer closed by hand is detached: the run goes on without it
    sim = scene(drum=False)
    w = sim.output(tmp_path / "d.h5", every=10)
    sim.run(steps=20, progress=False)
    w.close()
    sim.run(steps=20, progress=False)
    assert read_trajectory(tmp_path / "d.h5")["frames"] == 3


def test_version_1_trajectory_is_read_and_gets_its_views(tmp_path):
    """A trajectory of format version 1 (``material``, no ``mass``, HyperSlab XDMF) is
    still read, and ``hidem xdmf`` gives it the views every reader needs."""
    from hidem.cli import main
    p = tmp_path / "v1.h5"
    n, F = 5, 3
    rng = np.random.default_rng(0)
    pos = rng.random((F, n, 3))
    with h5py.File(p, "w") as f:
        f.attrs["hidem_format_version"] = 1
        part = f.create_group("particles/all")
        g = part.create_group("position")
        g["value"] = pos
        g["step"] = np.array([0, 10, 20])
        g["time"] = np.array([0.0, 1e-3, 2e-3])
        part["radius"] = np.full(n, 1e-3)
        part["id"] = np.arange(n, dtype=np.int32)
        part["material"] = np.array([0, 1, 0, 1, 0], dtype=np.int32)
    tr = read_trajectory(p)
    assert np.array_equal(tr["material"], [0, 1, 0, 1, 0]) and "mass" not in tr
    assert np.array_equal(read_frame(p, 1)["material"], [0, 1, 0, 1, 0])
    assert main(["xdmf", str(p), "--check"]) == 0
    _, _, steps = _meshio_series(tmp_path / "v1.xmf")
    for k, (t, pdata, _) in enumerate(steps):
        assert np.array_equal(pdata["position"], pos[k])
        assert np.array_equal(pdata["material"], [0, 1, 0, 1, 0])
    with pytest.raises(HidemError, match="appends to version 2 only"):
        TrajectoryWriter(p, read_frame(p, 0), append=True)
