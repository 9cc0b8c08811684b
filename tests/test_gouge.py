"""The sheared gouge, the direct-shear box and the wave probe (hidem/scenes_gouge.py),
the contact network's XDMF lines (hidem/io/network.py)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

import hidem
from hidem import scenes, scenes_gouge as sg
from hidem.io.network import NetworkWriter, pair_network

# a small gouge: 8 x 4 mean diameters across, 6 thick (some 300 grains), consolidated
SMALL = dict(length=8, width=4, height=6, consolidate_time=1.0)


@pytest.fixture(scope="module")
def small_gouge():
    cell = sg.gouge(**SMALL)
    yield cell
    cell.close()


def _same_bits(a: hidem.Simulation, b: hidem.Simulation) -> None:
    for name in ("positions", "velocities", "angular_velocities", "forces"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), name
    assert a.step == b.step and a.time == b.time


def test_consolidated_gouge_holds_its_normal_stress(small_gouge):
    """The servo brings the top plate's push within 1 % of sigma A (the consolidation's
    own criterion, held 5 intervals) with its gain from the measured stiffness (within
    [1/4, 1] of the estimate), which is below the estimate of columns of spheres (a
    random packing carries the load on fewer paths); without gravity the bottom plate carries the same push (within 2 %: the
    layer's inertia while it still settles)."""
    c = small_gouge
    assert c.consolidation["settled"], c.consolidation
    k = c.consolidation
    assert 0 < k["stiffness_measured"] < k["stiffness_estimate"]
    assert c.servo.stiffness == k["stiffness_servo"] == \
        min(max(k["stiffness_measured"], 0.25 * k["stiffness_estimate"]),
            k["stiffness_estimate"])
    assert abs(c.normal_stress() - c.stress) < 0.01 * c.stress
    assert -c.bottom.force[1] == pytest.approx(c.top.force[1], rel=0.02)


def test_sheared_gouge_restarts_bit_for_bit_with_its_servo_and_plates(small_gouge, tmp_path):
    """Checkpoint mid-shear (ShearCell.save: the core's checkpoint and the plates', the
    servo's and the records' Python-side state), go on, restart, go on as far: the same
    bits in every particle array, the same servo history and records. A wave probe in
    between (on its own copies) leaves the run's bits as they were."""
    ck = tmp_path / "gouge.ckpt"
    first = sg.ShearCell.restart(_save(small_gouge, tmp_path / "start.ckpt"))
    try:
        first.shear(0.03)
        first.save(ck)
        saved_history = len(first.servo.history)
        sg.wave_probe(first)
        first.shear(0.03)
        second = sg.ShearCell.restart(ck)
        try:
            assert len(second.servo.history) == saved_history
            second.shear(0.03)
            _same_bits(first.sim, second.sim)
            assert second.servo.history == first.servo.history
            assert second.records == first.records
            assert second.strain() == first.strain() and second.strain() > 0.05
            assert np.array_equal(second.top.velocity, first.top.velocity)
        finally:
            second.close()
    finally:
        first.close()


def _save(cell, path):
    cell.save(path)
    return path


@pytest.mark.slow
def test_gouge_sheared_dilates_and_its_friction_is_that_of_frictional_spheres(tmp_path):
    """Shearing a consolidated frictional gouge (mu = 0.5, I = 0.01) to a strain of 0.8:
    after a strain of 0.3 the layer has dilated (Reynolds: its mean thickness more than
    0.03 mean diameters above that at the start, some 0.4 % of its 8 diameters; the
    thickness fluctuates by about 0.04 diameters with the servo); the mean tau/sigma
    lies between 0.25 and 0.55 (GDR MiDi 2004 and da Cruz et al. 2005: mu(I = 0.01)
    about 0.3-0.45 for frictional spheres; wide, since the cell is small and the mean
    is over a strain of 0.5); the servo holds the mean normal stress
    within 10 % (it lags a dilating layer by its damping times the dilation rate over the
    area: some +7 % here); the bottom plate is dragged by the mean shear force of the top plate
    (momentum balance of the layer: within 10 % of the mean, the layer's own
    acceleration averaging out)."""
    cell = sg.gouge(length=10, width=5, height=8, consolidate_time=1.0)
    try:
        h0 = cell.thickness()
        fb = []
        cell.sim.attach(lambda s: fb.append(float(cell.bottom.force[0])),
                        every=cell.record_every)
        cell.shear(0.8)
        r = {k: np.asarray(v) for k, v in cell.records.items()}
        late = r["strain"] > 0.3
        mu = r["tau"][late].mean() / r["sigma"][late].mean()
        assert 0.25 < mu < 0.55, mu
        assert abs(r["sigma"][late].mean() - cell.stress) < 0.1 * cell.stress
        dil = r["thickness"][late].mean() - h0
        assert dil > 0.03 * cell.mean_diameter, dil / cell.mean_diameter
        n = int(late.sum())
        tau_bottom = np.array(fb[-n:]).mean() / cell.area
        assert tau_bottom == pytest.approx(r["tau"][late].mean(), rel=0.1)
    finally:
        cell.close()


def test_wave_probe_is_linear_and_arrives_after_the_pulse(small_gouge):
    """The transmitted wave: its first arrival is after the pulse started and before the
    window's end, the peak after the arrival; halving the pulse halves the amplitude
    within 10 % and keeps the arrival (within 2 steps). Not closer: the Hertz contacts'
    stiffness goes as f^(1/3), a pulse of 1 % of the stress changes it by well under
    1 %, but the contacts near zero force open and close and some sliding ones stick,
    which makes a packing's response linear only to some percent (5-8 % measured
    here)."""
    c = small_gouge
    a = sg.wave_probe(c, amplitude=0.01)
    b = sg.wave_probe(c, amplitude=0.005)
    win = 4 * a["transit_estimate"]
    assert 0 < a["arrival_time"] < a["peak_time"] < win
    assert 0.001 < a["amplitude_rel"] < 0.1
    assert b["amplitude"] == pytest.approx(0.5 * a["amplitude"], rel=0.1)
    assert abs(b["arrival_time"] - a["arrival_time"]) <= 2 * a["dt"]


@pytest.mark.slow
def test_wave_takes_longer_across_a_thicker_layer():
    """Across a layer twice as thick the first arrival comes 1.5 to 2.6 times later (2 for
    a wave of the same speed; the speed varies with the packing, and the threshold
    crossing of a broadening pulse comes relatively earlier in the thick layer)."""
    t = []
    for h in (6, 12):
        cell = sg.gouge(length=8, width=4, height=h, consolidate_time=1.0)
        try:
            assert cell.consolidation["settled"]
            t.append(sg.wave_probe(cell)["arrival_time"])
        finally:
            cell.close()
    assert 1.5 < t[1] / t[0] < 2.6, t


def test_contact_network_carries_the_normal_stress_across_a_plane(small_gouge, tmp_path):
    """The network written as XDMF lines: every DataItem names a dataset of its declared
    shape, one line per touching pair, the normal forces those of the contacts; and the
    y forces of the contacts across the mid plane sum to the plate's push sigma A (Cauchy:
    the stress is the force across a plane; within 5 %, the layer is quasi-static)."""
    c = small_gouge
    w = NetworkWriter(tmp_path / "net.h5")
    net = w.write(c.sim)
    xmf = w.write_xdmf()
    root = ET.parse(xmf).getroot()
    grids = root.find("Domain").find("Grid").findall("Grid")
    assert len(grids) == 1
    g = grids[0]
    m = len(net["i"])
    assert g.find("Topology").get("TopologyType") == "Polyline"
    assert int(g.find("Topology").get("NumberOfElements")) == m
    with h5py.File(tmp_path / "net.h5") as f:
        for item in g.iter("DataItem"):
            name = item.text.split(":", 1)[1]
            dims = tuple(int(x) for x in item.get("Dimensions").split())
            assert f[name].shape == dims, name
        fr = f["frames/000000"]
        assert np.array_equal(fr["normal_force"][()], net["normal_force"])
        pts = fr["points"][()]
    centres = c.sim.positions
    assert np.array_equal(pts[0::2], centres[net["i"]])
    # the second end is the partner or its periodic image (one box length along x or z)
    box = c.sim.box[1] - c.sim.box[0]
    off = (pts[1::2] - centres[net["j"]]) / np.where([1, 0, 1], box, 1.0)
    # (up to the rounding of x_i + (x_j - x_i))
    assert np.allclose(off, np.round(off), atol=1e-9) and np.all(np.round(off[:, 1]) == 0)
    x = c.sim.positions
    ymid = 0.5 * (c.top.position[1] + c.bottom.position[1])
    yi, yj = x[net["i"], 1], x[net["i"], 1] + net["branch"][:, 1]
    across = (yi < ymid) != (yj < ymid)
    # force on the lower particle of each pair crossing the plane, from the upper one
    fy = np.where(yi[across] < ymid, net["force"][across, 1], -net["force"][across, 1])
    assert -fy.sum() == pytest.approx(c.stress * c.area, rel=0.05)
    assert np.all(net["normal_force"][across] > -1e-12)


def test_pair_network_matches_the_contact_list(small_gouge):
    c = small_gouge
    net = pair_network(c.sim)
    con = c.sim.contacts()
    assert len(net["i"]) == int((con["j"] >= 0).sum()) > 0
    d = np.linalg.norm(net["branch"], axis=1)
    r = c.sim.radii
    assert np.all(d < r[net["i"]] + r[net["j"]])       # touching, nearest image


@pytest.mark.slow
def test_direct_shear_box_shears_under_its_normal_load(tmp_path):
    """The split box: consolidated under the lid's servo (within 1 %), pushed to a
    displacement of 0.15 of the sample's thickness: the shear force is positive and its
    mean over the second half between 0.2 and 0.8 sigma A (the box's own friction on
    the frame included: a wide band), the lower frame stays put, the upper frame has
    moved V t; run_experiment writes every output (network XDMF, frames, plots,
    summary with the probes' travel times)."""
    cell = sg.direct_shear(length=10, width=5, height=8, consolidate_time=1.0)
    try:
        assert cell.consolidation["settled"], cell.consolidation
        s = sg.run_experiment(cell, tmp_path / "ds", strain=0.15, frames=2, probes=True)
        r = {k: np.asarray(v) for k, v in cell.records.items()}
        late = r["strain"] > 0.075
        ratio = r["tau"][late].mean() / r["sigma"][late].mean()
        assert 0.2 < ratio < 0.8, ratio
        for w in range(cell.sim.n_walls):
            moved = cell.sim.wall_state(w)["translation"][0]
            want = cell.displacement() if w in cell.frame else 0.0
            assert moved == pytest.approx(want, rel=1e-9, abs=1e-15)
        out = tmp_path / "ds"
        for f in ("direct_shear.h5", "direct_shear.xmf", "direct_shear_contacts.h5",
                  "direct_shear_contacts.xmf", "frame_000.png", "frame_002.png",
                  "stress_dilation.png", "force_distribution.png", "wave_probe.png",
                  "direct_shear.ckpt", "direct_shear.ckpt.cell.json"):
            assert (out / f).is_file(), f
        summary = json.loads((out / "summary.json").read_text())
        assert len(summary["wave_probe_arrivals"]) == 3
        assert all(t > 0 for _, t in summary["wave_probe_arrivals"])
        assert s["strain"] == pytest.approx(0.15, rel=1e-3)
    finally:
        cell.close()


def test_bad_input_is_refused_before_anything_runs(tmp_path):
    assert scenes.gouge is sg.gouge and scenes.direct_shear is sg.direct_shear
    with pytest.raises(ValueError, match="length"):
        sg.gouge(length=2)
    with pytest.raises(ValueError, match="stress"):
        sg.gouge(stress=-1.0)
    with pytest.raises(ValueError, match="spread"):
        sg.direct_shear(spread=0.7)
    with pytest.raises(ValueError, match="cell.json"):
        sg.ShearCell.restart(tmp_path / "none.ckpt")


def test_probes_during_shear_come_once_at_each_multiple(small_gouge, tmp_path):
    """shear(strain, probe_every=...) probes at each multiple of the interval once (the
    strain reached within a step of it), the run itself as without probes."""
    cell = sg.ShearCell.restart(_save(small_gouge, tmp_path / "p.ckpt"))
    bare = sg.ShearCell.restart(tmp_path / "p.ckpt")
    try:
        cell.shear(0.03, probe_every=0.01)
        bare.shear(0.03)
        got = [p["strain"] for p in cell.probes]
        step = cell.shear_velocity * cell.sim.dt / cell.shear_start[1]
        assert len(got) == 3
        assert np.all(np.abs(np.array(got) - [0.01, 0.02, 0.03]) <= step)
        _same_bits(cell.sim, bare.sim)
    finally:
        cell.close()
        bare.close()
