"""The catalogue of bad inputs to the Python layer (issue 17): each is refused at the call
with ValueError or hidem.HidemError whose message names the parameter, the value or the
rule (``pattern``), and the simulation is left as it was (particles, clock, counters,
settings, walls, materials and observers equal before and after).

Every case here was accepted, or refused with a misleading message or exception type, by
the code before issue 17. ``bench/bad_input.py`` runs the same catalogue and prints its
counts.
"""

import math
import os

import numpy as np
import pytest

import hidem
from hidem import HidemError

REFUSED = (ValueError, HidemError)
OK = np.array([[0.1, 0.1, 0.1]])          # a free place in the scene (no overlap)
TWO = np.array([[0.1, 0.1, 0.1], [0.2, 0.1, 0.1]])
SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
PENTAGRAM = [[math.cos(0.8 * math.pi * k), math.sin(0.8 * math.pi * k), 0] for k in range(5)]


def scene():
    """Two glass spheres 30 mm apart above a rigid floor, one step taken."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(hidem.GLASS)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, 0.01], [0.03, 0, 0.01]], 0.005,
                      velocities=[[0.1, 0, 0], [0, 0.2, 0]])
    sim.run(steps=1, progress=False)
    return sim


def _loose(sim):
    """A guard loose enough to tolerate any overlap (the case then tests what else
    refuses a pair at one centre)."""
    sim.set_guard(max_overlap=10.0, initial_overlap=5.0)
    return sim


def _id_three(sim):
    """A third particle with id 3: the next default id (the count, 3) is taken."""
    sim.add_particles(OK, 0.005, ids=[3])
    return sim


def _thin_periodic(sim):
    """Periodic along x in a box far thinner than 2 (2 r_max + skin)."""
    lo, hi = sim.positions.min(axis=0), sim.positions.max(axis=0)
    sim.set_periodic((True, False, False), (lo - 1e-4, [lo[0] + 2e-3, hi[1], hi[2]]))
    return sim


#: what a case needs done before the state is taken (its premise, not its change)
PREMISES = {"same-centre": _loose, "same-centre-as-old": _loose,
            "positions-setter-same-centre": _loose, "ids-default-clash": _id_three,
            "periodic-box-too-thin": _thin_periodic}


def _file(tmp):
    f = tmp / "a_file"
    f.write_text("not a folder")
    return f


def _garbage_h5(tmp):
    f = tmp / "corrupt.h5"
    f.write_bytes(b"\x89HDF\r\n\x1a\n" + os.urandom(4000))
    return f


def _writer(sim, path, **kw):
    from hidem.io.hdf5 import TrajectoryWriter
    return TrajectoryWriter(path, sim, **kw)


#: (id, call(sim, tmp_path), pattern of the message). A call that needs a prepared state
#: prepares it itself before the bad call; the state compared is taken after that.
S = hidem.Simulation
CASES = [
    # -- the Simulation's constructor ----------------------------------------------------
    ("ctor-dt-True", lambda s, t: S(dt=True), r"dt = True must be a real number.*not bool"),
    ("ctor-dt-npbool", lambda s, t: S(dt=np.bool_(True)), r"dt = .*not bool"),
    ("ctor-dt-complex", lambda s, t: S(dt=1e-6 + 0j), r"dt = .*real number.*complex"),
    ("ctor-skin-str", lambda s, t: S(skin="0.001"), r"skin = '0\.001' must be a real number"),
    ("ctor-skin-True", lambda s, t: S(skin=True), r"skin = True .*not bool"),
    ("ctor-initial-above-max", lambda s, t: S(initial_overlap=0.9, max_overlap=0.5),
     r"initial_overlap = 0\.9 is above max_overlap = 0\.5"),
    ("ctor-max-overlap-str", lambda s, t: S(max_overlap="0.5"),
     r"max_overlap = '0\.5' must be a real number"),
    ("ctor-regions-fraction", lambda s, t: S(regions=(2.7, 1, 1)),
     r"regions = \(2\.7, 1, 1\): give an int or \(nx, ny, nz\) of ints"),
    ("ctor-regions-overflow", lambda s, t: S(regions=(100000,) * 3),
     r"makes 1000000000000000 regions.*1000000 in all at most"),
    ("ctor-regions-huge-int", lambda s, t: S(regions=10**8),
     r"regions = 100000000 must be an integer in \[1, 1000000\]"),
    ("ctor-regions-float", lambda s, t: S(regions=1.5), r"regions = 1\.5: give an int"),
    ("ctor-regions-bool-tuple", lambda s, t: S(regions=(True, 1, 1)),
     r"regions = \(True, 1, 1\): give an int"),
    ("ctor-sort-every-True", lambda s, t: S(sort_every=True),
     r"sort_every = True must be an integer"),
    ("ctor-memory-limit-True", lambda s, t: S(memory_limit=True),
     r"memory_limit = True must be an integer"),
    ("ctor-check-dt-str", lambda s, t: S(check_dt="no"), r"check_dt = 'no' must be True or"),
    ("ctor-law-list", lambda s, t: S(law=["hertz"]), r"law = \['hertz'\] is unknown"),
    # -- settings of a simulation --------------------------------------------------------
    ("dt-True", lambda s, t: setattr(s, "dt", True), r"dt = True .*not bool"),
    ("dt-complex", lambda s, t: setattr(s, "dt", np.complex128(1e-6)),
     r"dt = .*real number.*complex"),
    ("skin-True", lambda s, t: setattr(s, "skin", True), r"skin = True .*not bool"),
    ("skin-str", lambda s, t: setattr(s, "skin", "0.001"), r"skin = '0\.001' must be a real"),
    ("guard-initial-above-max", lambda s, t: s.set_guard(initial_overlap=0.9),
     r"initial_overlap = 0\.9 is above max_overlap = 0\.5"),
    ("guard-max-below-initial", lambda s, t: s.set_guard(max_overlap=0.001),
     r"initial_overlap = 0\.01 is above max_overlap = 0\.001"),
    ("guard-max-str", lambda s, t: s.set_guard(max_overlap="0.5"),
     r"max_overlap = '0\.5' must be a real number"),
    ("guard-energy-str", lambda s, t: s.set_guard(energy_guard="no"),
     r"energy_guard = 'no' must be True or False"),
    ("guard-check-dt-str", lambda s, t: s.set_guard(check_dt="no"),
     r"check_dt = 'no' must be True or False"),
    ("gravity-complex", lambda s, t: setattr(s, "gravity", (0, 0, -9.81j)),
     r"gravity must be real numbers, got an array of complex numbers"),
    ("gravity-str", lambda s, t: setattr(s, "gravity", ["a", 0, 0]),
     r"gravity must be real numbers, got an array of strings"),
    ("gravity-bool", lambda s, t: setattr(s, "gravity", (True, False, True)),
     r"gravity must be real numbers, got an array of booleans"),
    ("central-mu-str", lambda s, t: s.set_central_gravity(mu="1"),
     r"mu = '1' must be a real number"),
    ("central-mu-True", lambda s, t: s.set_central_gravity(mu=True), r"mu = True .*not bool"),
    ("central-enabled-str", lambda s, t: s.set_central_gravity(mu=1.0, enabled="no"),
     r"enabled = 'no' must be True or False"),
    ("central-center-complex", lambda s, t: s.set_central_gravity((0, 1j, 0), mu=1.0),
     r"center must be real numbers"),
    ("regions-fraction", lambda s, t: setattr(s, "regions", (2.7, 1, 1)),
     r"regions = \(2\.7, 1, 1\): give an int"),
    ("regions-huge-int", lambda s, t: setattr(s, "regions", 10**8),
     r"regions = 100000000 must be an integer in \[1, 1000000\]"),
    ("regions-overflow", lambda s, t: setattr(s, "regions", (100000,) * 3),
     r"makes 1000000000000000 regions"),
    ("regions-float", lambda s, t: setattr(s, "regions", 1.5), r"regions = 1\.5: give an int"),
    ("regions-np-float", lambda s, t: setattr(s, "regions", (np.float64(2.0), 1, 1)),
     r"regions = .*give an int"),
    # -- particles -------------------------------------------------------------------------
    ("positions-complex", lambda s, t: s.add_particles([[0.1 + 1j, 0.1, 0.1]], 0.005),
     r"positions must be real numbers, got an array of complex numbers"),
    ("positions-str", lambda s, t: s.add_particles([["0.1", "0.1", "0.1"]], 0.005),
     r"positions must be real numbers, got an array of strings"),
    ("positions-bool", lambda s, t: s.add_particles([[True, False, True]], 0.005),
     r"positions must be real numbers, got an array of booleans"),
    ("positions-ragged", lambda s, t: s.add_particles([[0.1, 0.1, 0.1], [0.2, 0.1]], 0.005),
     r"positions must be real numbers"),
    ("radii-complex", lambda s, t: s.add_particles(OK, 0.005 + 0j),
     r"radii must be real numbers, got an array of complex numbers"),
    ("radii-str", lambda s, t: s.add_particles(OK, "0.005"),
     r"radii = '0\.005' must be real numbers, not str"),
    ("velocities-complex", lambda s, t: s.add_particles(OK, 0.005, velocities=[[1j, 0, 0]]),
     r"velocities must be real numbers"),
    ("angular-velocities-str", lambda s, t: s.add_particles(
        OK, 0.005, angular_velocities=[["x", 0, 0]]), r"angular_velocities must be real"),
    ("fixed-str", lambda s, t: s.add_particles(OK, 0.005, fixed="no"),
     r"fixed = 'no' must be True/False values, not str"),
    ("fixed-2", lambda s, t: s.add_particles(OK, 0.005, fixed=2),
     r"fixed must be True/False values \(or 0/1\), got 2"),
    ("fixed-float", lambda s, t: s.add_particles(OK, 0.005, fixed=[0.5]),
     r"fixed must be True/False values"),
    ("fixed-length", lambda s, t: s.add_particles(TWO, 0.005, fixed=[True, False, True]),
     r"fixed must be one True/False or an array of shape \(2,\).*got shape \(3,\)"),
    ("ids-duplicate", lambda s, t: s.add_particles(TWO, 0.005, ids=[7, 7]),
     r"ids: 7 is given 2 times; ids must be unique"),
    ("ids-clash", lambda s, t: s.add_particles(OK, 0.005, ids=[1]),
     r"ids: 1 is already the id of a particle"),
    ("ids-default-clash", lambda s, t: s.add_particles([[0.3, 0.1, 0.1]], 0.005),
     r"ids: 3 is already the id of a particle"),
    ("ids-above-int32", lambda s, t: s.add_particles(OK, 0.005, ids=[2**32 + 7]),
     r"ids: 4294967303 is above 2147483647"),
    ("ids-below-int32", lambda s, t: s.add_particles(OK, 0.005, ids=[-2**31 - 1]),
     r"ids: -2147483649 is below -2147483648"),
    ("ids-fraction", lambda s, t: s.add_particles(OK, 0.005, ids=[3.7]),
     r"ids must be integers, got 3\.7"),
    ("ids-str", lambda s, t: s.add_particles(OK, 0.005, ids=["a"]),
     r"ids must be integers, got an array of strings"),
    ("ids-uint64-huge", lambda s, t: s.add_particles(OK, 0.005, ids=np.array([2**63],
                                                                            np.uint64)),
     r"ids: 9223372036854775808 is beyond the range"),
    ("same-centre", lambda s, t: s.add_particles([[0.1, 0.1, 0.1]] * 2, 0.005),
     r"particles 2 and 3 have the same centre \[0\.1, 0\.1, 0\.1\]"),
    ("same-centre-as-old", lambda s, t: s.add_particles(s.positions[:1], 0.004),
     r"particles 0 and 2 have the same centre"),
    ("positions-setter-complex", lambda s, t: setattr(
        s, "positions", s.positions.astype(complex)), r"positions must be real numbers"),
    ("positions-setter-same-centre", lambda s, t: setattr(
        s, "positions", [[0, 0, 0.01], [0, 0, 0.01]]),
     r"particles 0 and 1 have the same centre"),
    ("velocities-setter-str", lambda s, t: setattr(s, "velocities", [["a", 0, 0]] * 2),
     r"velocities must be real numbers, got an array of strings"),
    # -- walls -----------------------------------------------------------------------------
    ("wall-index-fraction", lambda s, t: s.set_wall_motion(0.5, velocity=(1, 0, 0)),
     r"index = 0\.5 must be an integer index of a wall"),
    ("wall-index-bool", lambda s, t: s.set_wall_motion(True, velocity=(1, 0, 0)),
     r"index = True must be an integer index of a wall"),
    ("wall-index-str", lambda s, t: s.set_wall_motion("0", velocity=(1, 0, 0)),
     r"index = '0' must be an integer index of a wall"),
    ("wall-velocity-complex", lambda s, t: s.set_wall_motion(0, velocity=(1j, 0, 0)),
     r"velocity must be real numbers, got an array of complex"),
    ("wall-state-fraction", lambda s, t: s.wall_state(0.5),
     r"index = 0\.5 must be an integer index"),
    ("plane-normal-complex", lambda s, t: hidem.Plane((0, 0, 0), (0, 0, 1j)),
     r"Plane normal must be real numbers"),
    ("plane-material-True", lambda s, t: hidem.Plane((0, 0, 0), (0, 0, 1), material=True),
     r"wall material must be None \(rigid\) or an index >= 0, got True"),
    ("cylinder-radius-str", lambda s, t: hidem.Cylinder((0, 0, 0), (0, 0, 1), "1"),
     r"Cylinder radius = '1' must be a real number"),
    ("cylinder-radius-True", lambda s, t: hidem.Cylinder((0, 0, 0), (0, 0, 1), True),
     r"Cylinder radius = True .*not bool"),
    ("cylinder-inside-str", lambda s, t: hidem.Cylinder((0, 0, 0), (0, 0, 1), 1.0,
                                                        inside="no"),
     r"Cylinder inside = 'no' must be True or False"),
    ("sphere-inside-str", lambda s, t: hidem.Sphere((0, 0, 0), 1.0, inside="false"),
     r"Sphere inside = 'false' must be True or False"),
    ("sphere-radius-True", lambda s, t: hidem.Sphere((0, 0, 0), True),
     r"Sphere radius = True .*not bool"),
    ("polygon-bow-tie", lambda s, t: s.add_wall(hidem.Polygon(
        [[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]])), r"outline crosses itself"),
    ("polygon-pentagram", lambda s, t: s.add_wall(hidem.Polygon(PENTAGRAM)),
     r"outline crosses itself"),
    ("polygon-collinear", lambda s, t: s.add_wall(hidem.Polygon(
        [[0, 0, 0], [1, 0, 0], [2, 0, 0]])), r"collinear"),
    ("polygon-complex", lambda s, t: hidem.Polygon(np.array(SQUARE) * 1j),
     r"Polygon vertices must be real numbers"),
    # -- observers and runs ------------------------------------------------------------
    ("attach-not-callable", lambda s, t: s.attach(5, every=10),
     r"attach: fn = 5 is not callable"),
    ("attach-every-True", lambda s, t: s.attach(print, every=True),
     r"every = True must be an integer"),
    ("attach-interval-str", lambda s, t: s.attach(print, interval="1"),
     r"interval = '1' must be a real number"),
    ("run-chunk-0", lambda s, t: s.run(steps=10, chunk=0, progress=False),
     r"chunk = 0 must be an integer in \[1,"),
    ("run-chunk-negative", lambda s, t: s.run(steps=10, chunk=-1, progress=False),
     r"chunk = -1 must be an integer"),
    ("run-chunk-fraction", lambda s, t: s.run(steps=10, chunk=2.5, progress=False),
     r"chunk = 2\.5 must be an integer"),
    ("run-steps-True", lambda s, t: s.run(steps=True, progress=False),
     r"steps = True must be an integer"),
    ("run-duration-str", lambda s, t: s.run(duration="1", progress=False),
     r"duration = '1' must be a real number"),
    ("run-progress-str", lambda s, t: s.run(steps=1, progress="no"),
     r"progress = 'no' must be True or False, or None"),
    ("output-under-a-file", lambda s, t: s.output(_file(t) / "out.h5", every=10),
     r"a_file is a file, not a folder"),
    ("output-append-corrupt", lambda s, t: _writer(s, _garbage_h5(t), append=True),
     r"cannot append to the trajectory .*corrupt\.h5 \(it is not an HDF5 file"),
    # -- materials -------------------------------------------------------------------------
    ("material-young-str", lambda s, t: hidem.Material(young="5e7"),
     r"Material\.young = '5e7' must be a real number, must be finite and > 0 \[Pa\] "
     r"\(not str\)"),
    ("material-density-complex", lambda s, t: hidem.Material(density=2500 + 0j),
     r"Material\.density = .* must be a real number.*not complex"),
    # -- checkpoints -------------------------------------------------------------------
    ("checkpoint-under-a-file", lambda s, t: s.checkpoint(_file(t) / "c.bin"),
     r"a_file is a file, not a folder"),
    ("checkpoint-to-a-folder", lambda s, t: s.checkpoint(t),
     r"is a folder; give a file name for the checkpoint"),
    ("checkpoint-every-under-a-file", lambda s, t: s.checkpoint_every(
        _file(t) / "c.bin", 10), r"a_file is a file, not a folder"),
    ("restart-a-folder", lambda s, t: hidem.Simulation.restart(t),
     r"cannot restart: .* is a folder, not a checkpoint file"),
    # periodic boundaries and Lees-Edwards shear (docs/periodic.md)
    ("ctor-periodic-without-box", lambda s, t: S(periodic=(True, False, False)),
     r"periodic = \(True, False, False\) needs box=\(lo, hi\)"),
    ("ctor-box-without-periodic", lambda s, t: S(box=((0, 0, 0), (1, 1, 1))),
     r"box = .* is given but periodic is None"),
    ("ctor-periodic-lo-above-hi", lambda s, t: S(periodic=(True,) * 3,
                                                 box=((0, 0, 0), (1, -1, 1))),
     r"box along y: lo = 0 m, hi = -1 m must have lo < hi"),
    ("ctor-periodic-two-flags", lambda s, t: S(periodic=(True, False),
                                               box=((0, 0, 0), (1, 1, 1))),
     r"periodic = .* must be 3 booleans"),
    ("shear-without-periodic", lambda s, t: setattr(s, "shear_rate", 1.0),
     r"needs x and y periodic; the periodic axes are none"),
    ("shear-nan", lambda s, t: setattr(s, "shear_rate", float("nan")),
     r"shear_rate = nan must be finite"),
    ("periodic-box-too-thin", lambda s, t: s.run(steps=1),
     r"periodic box along x is .* thinner than 2 \(2 r_max \+ skin\)"),
]


def state(sim) -> dict:
    """What a refused call must leave as it was."""
    st = sim.snapshot()
    st.update({f"count_{k}": v for k, v in sim.counts().items()})
    for k, v in sim.settings().items():
        st[f"setting_{k}"] = v["enabled"] if k == "central" else v
        if k == "central":
            st["central_center"], st["central_mu"] = v["center"], v["mu"]
    st["walls"] = sim.n_walls
    st["wall0"] = sim.wall_state(0)["velocity"]
    st["materials"] = len(sim.materials)
    st["observers"] = len(sim._observers)
    st["threads"], st["rotation"] = sim.threads, sim.rotation
    return st


def same(a: dict, b: dict) -> list:
    """Keys whose values differ."""
    return [k for k in a if k not in b or not np.array_equal(np.asarray(a[k], dtype=object),
                                                             np.asarray(b[k], dtype=object))]


def attempt(case, tmp_path) -> dict:
    """Run one case on a fresh scene: what was raised, whether the message matches and
    whether the state stayed. Used by the test and by bench/bad_input.py."""
    import re
    name, call, pattern = case
    sim = scene()
    out = {"case": name, "raised": None, "message": "", "clear": False, "unchanged": False}
    try:
        if name in PREMISES:
            PREMISES[name](sim)
        before = state(sim)
        try:
            call(sim, tmp_path)
        except Exception as e:  # noqa: BLE001 - the catalogue records what came
            out["raised"] = type(e).__name__
            out["message"] = str(e)
            out["clear"] = isinstance(e, REFUSED) and re.search(pattern, str(e)) is not None
        out["unchanged"] = not same(before, state(sim))
        out["changed"] = same(before, state(sim))
    finally:
        sim.close()
    return out


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_refused_clearly_and_state_unchanged(case, tmp_path):
    r = attempt(case, tmp_path)
    assert r["raised"] is not None, f"{case[0]}: accepted"
    assert r["clear"], f"{case[0]}: {r['raised']}: {r['message']!r} does not match " \
                       f"{case[2]!r}"
    assert r["unchanged"], f"{case[0]}: changed {r['changed']}"


def test_no_file_left_by_a_refused_output(tmp_path):
    sim = scene()
    with pytest.raises(ValueError, match="every = 0"):
        sim.output(tmp_path / "out.h5", every=0)
    assert sorted(os.listdir(tmp_path)) == []
    sim.close()


@pytest.mark.parametrize("make", [
    lambda: hidem.Material(young=np.float32(5e7)),
    lambda: hidem.Material(young=np.int64(50_000_000), poisson=np.float16(0.25)),
    lambda: hidem.Simulation(dt=np.float32(1e-6), skin=np.float32(1e-4)),
    lambda: hidem.Simulation(regions=(np.int8(2), np.uint16(1), np.int64(1))),
], ids=["young-float32", "young-int64-poisson-float16", "dt-skin-float32", "regions-np-ints"])
def test_numpy_scalars_are_numbers(make):
    """NumPy scalars of any int or float kind are valid numbers (they were refused as
    "must be finite and > 0")."""
    obj = make()
    if isinstance(obj, hidem.Material):
        assert obj.young == 5e7 and isinstance(obj.young, float)
    else:
        obj.close()


def test_numpy_ids_and_fixed_of_other_kinds_are_taken_exactly():
    """ids of any integer dtype within int32, 0/1 integers for fixed."""
    sim = scene()
    sim.add_particles(TWO, 0.005, ids=np.array([2**31 - 1, -2**31], dtype=np.int64),
                      fixed=np.array([1, 0], dtype=np.uint8))
    assert sim.ids[-2:].tolist() == [2**31 - 1, -2**31]
    assert sim.fixed[-2:].tolist() == [True, False]
    sim.close()
