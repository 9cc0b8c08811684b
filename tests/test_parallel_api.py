"""The Python side of the MPI layer (hidem_comm, hidem_parallel) in the build a user
gets from ``pip install .`` (without MPI): ``Simulation(comm=...)`` refuses what it cannot
do before anything runs, and ``counts()`` reports the load balance of the regions.
The runs on several ranks are tests/test_mpi.py (the program under mpirun)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

import hidem
from hidem import HidemError


def lattice_sim(n: int, regions, jitter: float = 0.0) -> hidem.Simulation:
    """n spheres of 4 mm on a lattice (spacing 8.8 mm), each moved by up to jitter [m]."""
    sim = hidem.Simulation(gravity=(0.0, 0.0, -9.81), regions=regions)
    m = sim.add_material(hidem.Material(young=5e6, density=2500.0, kn=2e3))
    pos, rad = hidem.packing.lattice(n, 0.004, origin=(0.01, 0.01, 0.01), spacing=2.2 * 0.004)
    pos = pos + np.random.default_rng(1).uniform(-jitter, jitter, pos.shape)
    sim.add_walls(hidem.walls.box((0, 0, 0), (0.3, 0.3, 0.3)))
    sim.add_particles(pos, rad, material=m)
    return sim


def bins(cnt: int, m: int) -> list:
    """Counts of m equal-count bins of cnt items (hidem_division's range_of)."""
    return [(q * cnt) // m - ((q - 1) * cnt) // m for q in range(1, m + 1)]


@pytest.mark.parametrize("bad", [object(), "COMM_WORLD", 0])
def test_comm_of_the_wrong_kind(bad):
    """Anything but an mpi4py communicator (or None) is a ValueError naming it."""
    with pytest.raises(ValueError, match="must be an mpi4py communicator"):
        hidem.Simulation(comm=bad)


class _FakeComm:
    """Quacks like an mpi4py communicator (py2f, Get_size) without MPI."""

    def py2f(self):
        return 0

    def Get_size(self):
        return 1


def test_comm_refused_by_the_build_without_mpi():
    """A communicator given to the build without MPI: HidemError saying how to build
    with MPI, and no simulation is left behind."""
    with pytest.raises(HidemError, match=r"built without MPI.*-Dmpi=enabled"):
        hidem.Simulation(comm=_FakeComm())


def test_mpi4py_world_refused_by_the_build_without_mpi():
    """The same with a real mpi4py MPI.COMM_WORLD (a mixed build: MPI in Python, none in
    hidem), when mpi4py is installed (make mpi installs it). In a child process: MPI
    initialised in the test process would leak its environment into the mpirun runs of
    tests/test_mpi.py."""
    if importlib.util.find_spec("mpi4py") is None:
        pytest.skip("mpi4py is not installed (make mpi installs it)")
    code = ("from mpi4py import MPI\nimport hidem\ntry:\n"
            "    hidem.Simulation(comm=MPI.COMM_WORLD)\nexcept hidem.HidemError as e:\n"
            "    print('refused:', e)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "refused:" in res.stdout and "built without MPI" in res.stdout, res.stdout


def test_no_comm_is_the_plain_run():
    """comm=None (the default): one rank, the run as before."""
    sim = lattice_sim(200, 1)
    sim.run(steps=5)
    c = sim.counts()
    assert c["ranks"] == 1 and c["max_over_mean_load"] == 1.0
    sim.close()


@pytest.mark.parametrize("n, regions", [(1000, (2, 1, 1)), (1000, (3, 1, 1)),
                                        (999, (2, 2, 1)), (1001, (2, 3, 2))])
def test_region_load_in_counts(n, regions):
    """With distinct coordinates and n below the plan's sample size (32768: every
    particle is sampled), the recursive quantile cuts give each slab, column and box
    exactly its equal-count share of its parent (the cut lies halfway between two
    neighbours): the largest region is the largest nested share, and
    region_max_over_mean_load = that / (n / K)."""
    nx, ny, nz = regions
    sim = lattice_sim(n, regions, jitter=1e-4)   # 0.1 mm: x, y, z all distinct
    sim.run(steps=2)
    k = nx * ny * nz
    largest = max(c for a in bins(n, nx) for b in bins(a, ny) for c in bins(b, nz))
    c = sim.counts()
    assert c["regions"] == k
    assert c["region_max_over_mean_load"] == pytest.approx(largest / (n / k), rel=1e-12)
    assert c["max_over_mean_load"] == 1.0   # one rank holds all regions
    sim.close()
