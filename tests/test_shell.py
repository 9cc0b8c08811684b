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


def test_a_settled_shell_is_kept_in_the_packing_cache(tmp_path):
    """scenes.shell(cache=folder) settles once and writes the settled positions; the
    next call with the same arguments reads them back (no settling) and builds the same
    scene; other arguments make another file."""
    kw = dict(n=300, core_radius=0.6 * (300 / 3000) ** 0.5, settle_time=0.3, seed=2)
    a, ia = scenes.shell(cache=tmp_path, **kw)
    files = list(tmp_path.glob("shell_settled_n300_s2_*.npz"))
    assert len(files) == 1 and not ia["settle"]["cached"]
    b, ib = scenes.shell(cache=tmp_path, **kw)
    assert ib["settle"]["cached"] and ib["settle"]["time"] == ia["settle"]["time"]
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.radii, b.radii)
    assert not b.velocities.any() and b.time == 0.0
    assert np.array_equal(ia["tracer_ids"], ib["tracer_ids"])
    assert scenes.shell_cache_file(300, kw["core_radius"], (0.02, 0.03), 9.81,
                                   scenes.SHELL_MATERIAL, "hertz", 2, 0.3, tmp_path) == files[0]
    c, ic = scenes.shell(cache=tmp_path, **dict(kw, seed=3))
    assert not ic["settle"]["cached"] and len(list(tmp_path.glob("*.npz"))) == 2
