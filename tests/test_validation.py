"""Bad inputs are refused, with a ValueError or hidem.HidemError whose message names the
bad value, and leave the simulation as it was (sim.snapshot() and the counters equal
before and after). Then the wrapper's contract: array passing, and the one choke point
(hidem.errors.call_core) that turns a core status into an exception.
"""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hidem
from hidem import HidemError, HidemInstabilityError, _core
from hidem.errors import call_core

REFUSED = (ValueError, HidemError)


def _scene():
    """Two glass spheres 30 mm apart above a rigid floor, one step taken."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(hidem.GLASS)
    sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    sim.add_particles([[0, 0, 0.01], [0.03, 0, 0.01]], 0.005,
                      velocities=[[0.1, 0, 0], [0, 0.2, 0]])
    sim.run(steps=1, progress=False)
    return sim


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def refused(sim, fn, pattern):
    """fn() must raise ValueError / HidemError matching pattern, with the particle state,
    the clock, the counters and the walls unchanged."""
    snap, counts, walls = sim.snapshot(), sim.counts(), sim.n_walls
    with pytest.raises(REFUSED, match=pattern) as info:
        fn()
    assert _same(snap, sim.snapshot())
    after = sim.counts()
    for key in ("particles", "step", "walls"):
        assert after[key] == counts[key], key
    assert sim.n_walls == walls
    return info.value


@pytest.fixture
def sim():
    s = _scene()
    yield s
    s.close()


# ---------------------------------------------------------------------------------------
# particles
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("radius,shown", [(0.0, r"0\.0"), (-1e-3, r"-0\.001"),
                                          (float("nan"), "nan")])
def test_bad_radius(sim, radius, shown):
    refused(sim, lambda: sim.add_particles([[0.1, 0.1, 0.1]], radius),
            rf"radii\[0\].*{shown}")
    # the core refuses it too, naming the particle and the value
    n = 1
    z = np.zeros((n, 3))
    with pytest.raises(HidemError, match=r"particle 0: radius"):
        call_core(_core.hd_set_particles, sim.handle, z.T, z.T, z.T, np.array([radius]),
                  np.ones(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.int32))
    assert sim.n == 2


def test_messages_show_numpy_values_as_numbers(sim):
    """A value that came as a NumPy number reads as the number in the message
    ("-0.001"), not as its repr ("np.float64(-0.001)")."""
    neg = np.float64(-1e-3)
    for fn, text in ((lambda: sim.add_particles([[0.1, 0.1, 0.1]], np.array([neg])),
                      "radii[0] = -0.001 "),
                     (lambda: hidem.Sphere((0, 0, 0), neg), "radius = -0.001 "),
                     (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), neg), "radius = -0.001 "),
                     (lambda: hidem.Material(young=neg), "young = -0.001 "),
                     (lambda: hidem.Plane((0, 0, 0), np.zeros(3)), "got [0.0, 0.0, 0.0]")):
        with pytest.raises(ValueError) as e:
            fn()
        assert text in str(e.value) and "np." not in str(e.value), str(e.value)


@pytest.mark.parametrize("field", ["positions", "velocities", "angular_velocities"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_vectors(sim, field, bad):
    v = np.array([[0.1, 0.1, 0.1]])
    vec = np.array([[0.0, bad, 0.0]])
    kw = {"positions": vec} if field == "positions" else {"positions": v, field: vec}
    refused(sim, lambda: sim.add_particles(radii=0.001, **kw), rf"{field}\[0\].*{bad}")
    # and through the setters of the whole state
    arr = getattr(sim, field)
    arr[1, 2] = bad
    refused(sim, lambda: setattr(sim, field, arr), rf"{field}\[1\].*{bad}")


def test_overlapping_particles(sim):
    """A new sphere overlapping an existing one by 20 % of the radius (the tolerance
    initial_overlap is 1 %): refused, naming both particles and the overlap."""
    e = refused(sim, lambda: sim.add_particles([[0.009, 0, 0.01]], 0.005),
                r"particles 0 and 2 overlap by 0\.2\b.*initial_overlap = 0\.01")
    assert "set_guard" in str(e)
    # within the tolerance it is accepted (0.5 % overlap)
    sim.add_particles([sim.positions[1] - [0.0, 0.00996, 0.0]], 0.005)
    assert sim.n == 3


def test_particle_overlapping_a_wall(sim):
    refused(sim, lambda: sim.add_particles([[0.1, 0.0, 0.004]], 0.005),
            r"particle 2 overlaps wall 0 by 0\.2\b")


def test_wall_added_through_particles_is_refused_at_run(sim):
    """A wall placed through a sphere is accepted by add_wall (walls do not see the
    particles) but the run refuses to start, naming the particle, the wall and the
    overlap, with nothing stepped."""
    sim.add_wall(hidem.Plane((0, 0, 0.008), (0, 0, 1)))
    refused(sim, lambda: sim.run(steps=5, progress=False),
            r"particle 0 and wall 1 overlap by\s+0\.6000")


def test_unknown_material_index(sim):
    refused(sim, lambda: sim.add_particles([[0.1, 0.1, 0.1]], 0.001, material=3),
            r"material index 3 does not exist")
    refused(sim, lambda: sim.add_particles([[0.1, 0.1, 0.1]], 0.001, material=-1),
            r"material index -1 does not exist")
    refused(sim, lambda: sim.add_particles([[0.1, 0.1, 0.1]], 0.001, material=0.5),
            r"integer")
    refused(sim, lambda: sim.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1), material=2)),
            r"wall material 2 does not exist")
    with pytest.raises(HidemError, match=r"wall material 4 does not exist"):
        call_core(_core.hd_add_wall, sim.handle, 1, np.zeros(3), np.array([0, 0, 1.0]),
                  0.0, 0.0, 0, np.zeros((3, 1), order="F"), 5)
    z = np.zeros((1, 3))
    with pytest.raises(HidemError, match=r"particle 0: material 6 does not exist"):
        call_core(_core.hd_set_particles, sim.handle, z.T, z.T, z.T, np.array([1e-3]),
                  np.array([7], np.int32), np.zeros(1, np.int32), np.zeros(1, np.int32))
    assert sim.counts()["walls"] == 1 and sim.n == 2


@pytest.mark.parametrize("kw,pattern", [
    (dict(positions=[[0.1, 0.1]]), r"positions must have shape \(m, 3\), got \(1, 2\)"),
    (dict(positions=np.zeros((1, 3, 1))), r"positions must have shape"),
    (dict(positions=[[0.1, 0.1, 0.1]], velocities=[[1.0, 2.0]]),
     r"velocities must have shape \(1, 3\), got \(1, 2\)"),
    (dict(positions=[[0.1, 0.1, 0.1]], ids=[1, 2]), r"ids must have shape \(1,\)"),
])
def test_wrong_shapes(sim, kw, pattern):
    kw.setdefault("radii", 0.001)
    refused(sim, lambda: sim.add_particles(**kw), pattern)


def test_wrong_shape_of_the_state_setters(sim):
    refused(sim, lambda: setattr(sim, "positions", np.zeros((3, 3))),
            r"positions must have shape \(2, 3\), got \(3, 3\)")
    refused(sim, lambda: setattr(sim, "velocities", np.zeros(2)),
            r"velocities must have shape \(2, 3\)")


def test_radii_of_the_wrong_length_are_named(sim):
    refused(sim, lambda: sim.add_particles([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]],
                                           [0.001, 0.001, 0.001]), r"radii")


# ---------------------------------------------------------------------------------------
# materials, law, time step
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,value,pattern", [
    ("density", 0.0, r"density = 0\.0"), ("density", -1.0, r"density = -1\.0"),
    ("density", float("nan"), r"density = nan"), ("young", 0.0, r"young = 0\.0"),
    ("poisson", 0.5, r"poisson = 0\.5"), ("restitution", 0.0, r"restitution = 0\.0"),
    ("restitution", 1.5, r"restitution = 1\.5"), ("friction", -0.1, r"friction = -0\.1"),
    ("kn", 0.0, r"kn = 0\.0"),
])
def test_bad_material(sim, name, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        hidem.Material(**{name: value})
    # the core's own check, bypassing the Python dataclass: named with its index
    row = np.array(hidem.GLASS.as_row(), dtype=float)
    row[list(hidem.Material.__dataclass_fields__).index(name)] = value
    props = np.asfortranarray(np.stack([np.array(hidem.GLASS.as_row()), row]).T)
    core_name = {"young": "young", "density": "density"}.get(name, name)
    with pytest.raises(HidemError, match=rf"material 2.*{core_name}|material 2 has a non-"):
        call_core(_core.hd_set_materials, sim.handle, props)
    assert len(sim.materials) == 1
    sim.run(steps=1, progress=False)      # the old materials are still in force


def test_material_of_the_wrong_type():
    with pytest.raises(ValueError, match=r"young"):
        hidem.Material(young="1e9")


def test_bad_law_name():
    with pytest.raises(ValueError, match=r"law = 'hooke' is unknown"):
        hidem.Simulation(law="hooke")
    s = hidem.Simulation()
    with pytest.raises(HidemError, match=r"contact law 7 is unknown"):
        call_core(_core.hd_set_law, s.handle, 7)


def test_time_step_above_critical(sim):
    """A fixed dt above critical_dt is refused when the run starts, naming both."""
    dtc = sim.critical_dt
    sim.dt = 1.5 * dtc
    e = refused(sim, lambda: sim.run(steps=3, progress=False),
                r"dt = .* above the critical step")
    assert f"{dtc:.6g}" in str(e)
    # the core checks it on its own too (settings pushed past the Python check)
    call_core(_core.hd_set_settings, sim.handle, 1.5 * dtc, sim.skin, 0.5, 0.01, 1)
    refused(sim, lambda: call_core(_core.hd_advance, sim.handle, 3),
            r"time step dt =.*above the critical step")
    sim.dt = "auto"
    sim.run(steps=2, progress=False)
    assert sim.step == 3


@pytest.mark.parametrize("value", [0.0, -1e-6, float("nan"), "fast"])
def test_bad_dt_and_skin(value):
    s = hidem.Simulation()
    with pytest.raises(ValueError, match=r"dt = "):
        s.dt = value
    with pytest.raises(ValueError, match=r"skin = "):
        s.skin = value


def test_divergence_is_reported_and_blocks_further_runs():
    """dt 3x above the critical step with the check off: two spheres meeting at 4 m/s
    diverge at the first steps in contact; HidemInstabilityError names the step and the
    particles (the pair, when the overlap guard fires first; the fastest one, when the
    energy guard does), and the simulation refuses to go on until a new state is set."""
    s = hidem.Simulation(law="hertz", dt=1.0, check_dt=False)
    s.add_material(hidem.Material(young=1e7, restitution=1.0, friction=0.0))
    s.add_particles([[0, 0, 0], [0.0205, 0, 0]], 0.01,
                    velocities=[[2, 0, 0], [-2, 0, 0]], ids=[7, 8])
    s.dt = 3.0 * s.critical_dt
    with pytest.raises(HidemInstabilityError,
                       match=r"at step \d+.*(particles 7 and 8|particle 7 )"):
        s.run(steps=1000, progress=False)
    with pytest.raises(HidemError, match=r"diverged earlier"):
        s.run(steps=1, progress=False)


# ---------------------------------------------------------------------------------------
# walls
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("make,pattern", [
    (lambda: hidem.Plane((0, 0, 0), (0, 0, 0)), r"normal must be non-zero"),
    (lambda: hidem.Plane((0, float("nan"), 0), (0, 0, 1)), r"point must be 3 finite"),
    (lambda: hidem.Polygon([[0, 0, 0], [1, 0, 0]]), r"k >= 3, got \(2, 3\)"),
    (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), 0.0), r"radius = 0\.0"),
    (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), -1.0), r"radius = -1\.0"),
    (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 0), 1.0), r"axis must be non-zero"),
    (lambda: hidem.Cylinder((0, 0, 0), (0, 0, 1), 1.0, half_length=-1.0),
     r"half_length = -1\.0"),
])
def test_degenerate_walls_refused_by_the_python_layer(make, pattern):
    with pytest.raises(ValueError, match=pattern):
        make()


SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]


@pytest.mark.parametrize("verts,pattern", [
    ([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.5]], r"not in one plane"),
    ([[0, 0, 0], [2, 0, 0], [1, 0.3, 0], [2, 2, 0], [0, 2, 0]], r"not convex"),
    ([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]], r"repeated vertex"),
])
def test_degenerate_polygons_refused_by_the_core(sim, verts, pattern):
    refused(sim, lambda: sim.add_wall(hidem.Polygon(verts)), rf"polygon wall: .*{pattern}")
    iw = sim.add_wall(hidem.Polygon(SQUARE))      # a good one still goes in
    assert iw == 1 and sim.counts()["walls"] == 2


@pytest.mark.parametrize("verts", [
    [[0, 0, 0], [1, 0, 0], [2, 0, 0]],                                  # collinear
    [[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]],                       # bow tie
    [[math.cos(0.8 * math.pi * k), math.sin(0.8 * math.pi * k), 0] for k in range(5)],
])
def test_self_intersecting_or_flat_polygons_refused(sim, verts):
    # named by the Python layer before the core sees them (in the same words)
    refused(sim, lambda: sim.add_wall(hidem.Polygon(verts)), r"collinear|crosses itself")


def test_degenerate_walls_refused_by_the_core(sim):
    """The core's own checks (the Python layer is bypassed)."""
    h = sim.handle
    none = np.zeros((3, 1), order="F")
    z, up = np.zeros(3), np.array([0.0, 0.0, 1.0])
    cases = [
        ((1, z, z, 0.0, 0.0, 0, none, 0), r"normal/axis finite and non-zero"),
        ((3, z, up, 0.0, 0.0, 1, none, 0), r"radius =\s+0\.0+E\+00"),
        ((3, z, up, 1.0, float("nan"), 1, none, 0), r"half_length"),
        ((2, z, up, 0.0, 0.0, 0, np.asfortranarray(np.array([[0, 0, 0], [1, 0, 0.]]).T), 0),
         r"at least 3 vertices"),
        ((9, z, up, 0.0, 0.0, 0, none, 0), r"wall kind 9 is unknown"),
        # a bow tie has no net area but is not flat: the core (and so the program) names
        # the crossing, as the Python layer does, not "zero area"
        ((2, z, up, 0.0, 0.0, 0, np.asfortranarray(np.array(
            [[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0.]]).T), 0), r"crosses itself"),
        ((2, z, up, 0.0, 0.0, 0, np.asfortranarray(np.array(
            [[0, 0, 0], [1, 0, 0], [2, 0, 0.]]).T), 0), r"collinear"),
    ]
    for args, pattern in cases:
        refused(sim, lambda: call_core(_core.hd_add_wall, h, *args), pattern)
    assert sim.counts()["walls"] == 1


# ---------------------------------------------------------------------------------------
# the wrapper's contract
# ---------------------------------------------------------------------------------------

def test_call_core_turns_status_into_exceptions():
    def core(ierr, msg, *vals):
        return lambda: (*vals, ierr, msg)

    assert call_core(core(0, b"")) is None
    assert call_core(core(0, b"", 5)) == 5
    assert call_core(core(0, b"", 5, 6)) == (5, 6)
    for code, cls in ((1, HidemError), (3, HidemError), (4, HidemError), (5, HidemError),
                      (2, HidemInstabilityError)):
        with pytest.raises(cls, match=r"^what went wrong$") as info:
            call_core(core(code, b"what went wrong" + b" " * 1000))
        assert info.value.code == code
    # a real one: an unknown handle
    with pytest.raises(HidemError, match=r"no such simulation") as info:
        call_core(_core.hd_prepare, 987654)
    assert info.value.code == 5
    s = hidem.Simulation()
    s.close()
    with pytest.raises(HidemError, match="closed"):
        s.n


_COPY_PROBE = r"""
import sys
import numpy as np
import hidem
from hidem import _core
s = hidem.Simulation()
s.add_material(hidem.SAND)
s.add_particles(np.random.default_rng(1).uniform(0, 1, (20, 3)), 1e-3)
print("PROBE", flush=True)
sys.stdout.flush()
_core.hd_set_vector(s.handle, 2, np.zeros((20, 3), np.float32).T)   # must be copied
sys.stderr.flush()
print("HOT", file=sys.stderr, flush=True)
rng = np.random.default_rng(2)
s = hidem.Simulation(law="hertz", dt="auto")
s.add_material(hidem.SAND)
pos, r = hidem.packing.random_box(200, 1e-3, (0, 0, 0), (0.03, 0.03, 0.03), rng=rng)
s.add_particles(pos, r, velocities=rng.normal(0, 0.1, (200, 3)))
s.positions = s.positions
s.velocities = s.velocities
s.run(steps=20, progress=False)
s.forces, s.cards(), s.contacts(), s.energies(), s.snapshot()
_core.hd_set_vector(s.handle, 2, s.velocities.T)
"""


def test_hot_calls_copy_nothing(tmp_path):
    """(n, 3) C-ordered float64 arrays reach the core as they are: the Fortran (3, n)
    dummy arguments are their memory (hidem_particles). A build with
    -Dreport_array_copy=true (f2py then prints every copy on stderr) is made from this
    source tree into a scratch folder; in it a float32 array is reported as copied (the
    probe works) and the hot calls of a run report nothing."""
    src = Path(__file__).resolve().parents[1]
    if not (src / "meson.build").is_file():
        pytest.skip("needs the source tree (meson.build) beside tests/")
    site = tmp_path / "site"
    env = dict(os.environ, PATH=str(Path(sys.executable).parent) + os.pathsep
               + os.environ.get("PATH", ""))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-build-isolation",
                    "--no-deps", "--target", str(site), str(src),
                    "-Csetup-args=-Dreport_array_copy=true"],
                   check=True, env=env, capture_output=True, timeout=900)
    script = tmp_path / "probe.py"
    script.write_text(_COPY_PROBE)
    out = subprocess.run([sys.executable, "-P", str(script)], cwd=tmp_path,
                         env=dict(env, PYTHONPATH=str(site)), capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    probe, _, hot = out.stderr.partition("HOT")
    assert "copied an array" in probe, "the reporting build does not report copies"
    assert "copied an array" not in hot and "created an array" not in hot, hot


@pytest.mark.parametrize("convert", [
    lambda a: a.astype(np.float32), lambda a: np.asfortranarray(a), lambda a: a.tolist(),
    lambda a: np.ascontiguousarray(a[:, ::-1])[:, ::-1],       # negative strides
    lambda a: np.repeat(a, 2, axis=1)[:, ::2],                  # non-contiguous view
])
def test_other_layouts_and_dtypes_work(convert):
    """Any array-like of the right shape is accepted and gives the same state as a
    C-ordered float64 one (the copy is made on the way in), through the setter and
    straight into the core's (3, n) argument."""
    s = hidem.Simulation()
    s.add_material(hidem.SAND)
    s.add_particles(np.random.default_rng(3).uniform(0, 0.05, (10, 3)), 1e-4)
    v = np.random.default_rng(4).normal(0, 1, (10, 3))
    arr = convert(v)
    expect = np.asarray(arr, dtype=float)
    s.velocities = arr
    assert np.array_equal(s.velocities, expect)
    s.velocities = np.zeros((10, 3))
    core_arg = np.asarray(arr).T
    call_core(_core.hd_set_vector, s.handle, 2,
              core_arg.tolist() if isinstance(arr, list) else core_arg)
    assert np.array_equal(s.velocities, expect)


def test_wrong_dtypes_and_shapes_raise_cleanly():
    s = hidem.Simulation()
    s.add_material(hidem.SAND)
    s.add_particles([[0, 0, 0], [0.01, 0, 0]], 1e-3)
    snap = s.snapshot()
    with pytest.raises(ValueError):
        s.velocities = [["a", "b", "c"], [0, 0, 0]]
    with pytest.raises(HidemError, match=r"one row per particle"):
        call_core(_core.hd_set_vector, s.handle, 2, np.zeros((3, 5)))
    with pytest.raises(HidemError, match=r"values must be finite"):
        call_core(_core.hd_set_vector, s.handle, 2, np.full((3, 2), np.nan))
    with pytest.raises(HidemError, match=r"unknown field"):
        call_core(_core.hd_set_vector, s.handle, 9, np.zeros((3, 2)))
    with pytest.raises(HidemError, match=r"wrong particle count"):
        call_core(_core.hd_get_vector, s.handle, 1, 7)
    with pytest.raises((ValueError, TypeError)):
        _core.hd_set_vector(s.handle, 2, np.zeros((4, 2)))      # (4, n): not 3 rows
    assert _same(snap, s.snapshot())
