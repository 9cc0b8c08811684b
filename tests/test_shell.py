"""The spherical shell of issue 20 (hidem.scenes.shell) and the output of a varying
particle count (hidem.io.varying): the scene keeps its mass while the trench's sink
recycles into the ridge's source, its tracers lie on the initial equator, and the frames
of different counts are read back by h5py and named whole by the XDMF file."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

import hidem
from hidem import scenes
from hidem.io.varying import FrameWriter, write_xdmf


@pytest.fixture(scope="module")
def small_shell():
    sim, info = scenes.shell(n=800, core_radius=0.35, settle_time=0.4, speed=0.1)
    return sim, info


def test_shell_scene_keeps_its_mass_and_circulates(small_shell, tmp_path):
    sim, info = small_shell
    assert sim.n == 800
    x = sim.positions
    # settled on the core: resting on it, with the contacts' overlap under the weight
    # of the layers above (E = 2 MPa: a few % of a radius; the guard stops at 50 %)
    gap = np.linalg.norm(x, axis=1) - sim.radii - info["core_radius"]
    assert (gap >= -0.1 * sim.radii).all() and (gap < 0.02 * sim.radii).any()
    # the tracers: the spheres on the initial equator
    tr = np.isin(sim.ids, info["tracer_ids"])
    assert tr.sum() > 10 and np.abs(x[tr, 2]).max() < 2 * 0.03
    m0 = sim.masses.sum()
    w = FrameWriter(tmp_path / "s.h5", extra={"tracer": lambda s: np.isin(
        s.ids, info["tracer_ids"]).astype(np.int8)})
    w.write(sim)
    for _ in range(3):
        sim.run(duration=0.5, progress=False)
        w.write(sim)
        rs = info["source"].report()
        owed = rs["target"] - rs["inserted_mass"]
        # mass in the shell + mass the sink took that the source still owes: constant
        # (the source's own rate is 1e-12 kg/s: below the round-off of the sum)
        assert abs(sim.masses.sum() + owed - m0) <= 1e-9 * m0
    assert info["sink"].report()["removed"] > 0
    L = scenes.shell_angular_momentum(sim)
    assert np.isfinite(L).all()
    a = scenes.shell_sink_asymmetry(sim, info)
    assert -1.0 <= a <= 1.0
    # frames of their own counts, read back whole; the XDMF names each frame's datasets
    xmf = write_xdmf(tmp_path / "s.h5")
    with h5py.File(tmp_path / "s.h5") as f:
        counts = [f["frames"][k]["radius"].shape[0] for k in sorted(f["frames"])]
        assert counts[0] == 800 and counts[-1] == sim.n
        assert np.array_equal(f["frames"][sorted(f["frames"])[-1]]["id"][()], sim.ids)
    root = ET.parse(xmf).getroot()
    grids = root.findall(".//Grid[@GridType='Uniform']")
    assert len(grids) == 4
    for g, n in zip(grids, counts):
        geo = g.find("Geometry/DataItem")
        assert geo.get("Dimensions") == f"{n} 3"
        assert geo.text.startswith("s.h5:/frames/")
