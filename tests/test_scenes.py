"""Tests of hidem.scenes (the lottery drum, its steering controller, the dense box) and
of the demo script examples/lottery_drum.py --quick. No timed assertions."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hidem import scenes

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------
# the lottery drum
# ---------------------------------------------------------------------------------------

def test_lottery_drum_builds_and_turns():
    omega = 2.5
    sim = scenes.lottery_drum(n_balls=60, omega=omega, seed=1)
    info = sim.scene_info
    assert sim.n == 60
    assert sim.n_walls == 8 and list(info["drum_walls"]) == list(range(8))
    # two colours: two materials with the same properties, half the balls each
    assert len(sim.materials) == 2 and sim.materials[0] == sim.materials[1]
    counts = np.bincount(sim.material_indices, minlength=2)
    assert counts.tolist() == [30, 30]
    # colour 0 starts on the y < 0 side
    y = sim.positions[:, 1]
    assert y[sim.material_indices == 0].max() <= y[sim.material_indices == 1].min()
    # inside the drum's inscribed cylinder, in its lower part
    p = sim.positions
    rho = np.hypot(p[:, 1], p[:, 2])
    assert np.all(rho + info["ball_radius"] <= info["drum_radius"] * math.cos(math.pi / 6))
    assert np.all(np.abs(p[:, 0]) + info["ball_radius"] <= info["drum_length"] / 2)
    assert np.median(p[:, 2]) < 0.0
    np.testing.assert_allclose(sim.gravity, [0.0, 0.0, -9.81])

    res = sim.run(steps=300, progress=False)
    assert res["steps"] == 300
    for w in info["drum_walls"]:
        st = sim.wall_state(w)
        np.testing.assert_allclose(st["angular_velocity"], [omega, 0.0, 0.0])
        assert st["angle"] == pytest.approx(omega * sim.time, rel=1e-9)
    # the balls fell (gravity -z) and stayed in the drum
    p1 = sim.positions
    assert p1[:, 2].mean() < p[:, 2].mean()
    assert np.all(np.hypot(p1[:, 1], p1[:, 2]) < info["drum_radius"])


def test_set_drum_spin_changes_all_walls():
    sim = scenes.lottery_drum(n_balls=20, omega=0.0)
    scenes.set_drum_spin(sim, -1.5)
    for w in range(8):
        np.testing.assert_allclose(sim.wall_state(w)["angular_velocity"], [-1.5, 0, 0])
        np.testing.assert_allclose(sim.wall_state(w)["center"], [0, 0, 0])
    with pytest.raises(ValueError, match="omega"):
        scenes.set_drum_spin(sim, float("nan"))


@pytest.mark.parametrize("kw, word", [
    ({"n_balls": 0}, "n_balls"),
    ({"n_balls": 2.5}, "n_balls"),
    ({"ball_radius": -0.01}, "ball_radius"),
    ({"drum_radius": 0.0}, "drum_radius"),
    ({"drum_length": float("inf")}, "drum_length"),
    ({"n_balls": 100000}, "too many"),
    ({"ball_radius": 0.2}, "too big"),
    ({"law": "quadratic"}, "law"),
    ({"omega": float("nan")}, "omega"),
    ({"seed": -1}, "seed"),
])
def test_lottery_drum_bad_input(kw, word):
    with pytest.raises(ValueError, match=word):
        scenes.lottery_drum(**kw)


def _run_controller(ctrl, sim, every=10, duration=1.0):
    ctrl.attach(sim, every=every)
    angles = []
    sim.attach(lambda s: angles.append((s.time, s.wall_state(0)["angle"])), every=every)
    sim.run(duration=duration, progress=False)
    return angles


def test_controller_follows_the_schedule():
    sim = scenes.lottery_drum(n_balls=20, omega=0.0)
    ctrl = scenes.DrumController([(0.0, 0.0), (0.02, 4.0), (0.04, 4.0), (0.06, 1.0)])
    assert ctrl.omega_at(0.01) == pytest.approx(2.0)
    assert ctrl.omega_at(0.05) == pytest.approx(2.5)
    assert ctrl.omega_at(1.0) == pytest.approx(1.0)
    _run_controller(ctrl, sim, duration=0.1)
    # no stop asked for: the last rate holds
    np.testing.assert_allclose(sim.wall_state(0)["angular_velocity"], [1.0, 0, 0])
    assert not ctrl.stopped
    # the angle is the integral of the (piecewise constant per interval) spin rate
    ts = np.array([r[0] for r in ctrl.log])
    ws = np.array([r[2] for r in ctrl.log])
    # rates applied were the schedule's at the call times
    np.testing.assert_allclose(ws, [ctrl.omega_at(t) for t in ts])


@pytest.mark.parametrize("target", [0.3, 2.0])
def test_controller_stops_at_the_target_angle(target):
    sim = scenes.lottery_drum(n_balls=30, omega=0.0)
    ctrl = scenes.DrumController([(0.0, 0.0), (0.02, 5.0), (0.05, 5.0)], stop_angle=target,
                                 deceleration=60.0)
    _run_controller(ctrl, sim, duration=4.0)
    assert ctrl.stopped
    # the target may move on by whole turns when braking cannot make it
    assert (ctrl.target - target) % (2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    tol = 1e-9
    assert abs(ctrl.stop_angle_reached - ctrl.target) < tol
    for w in range(8):
        st = sim.wall_state(w)
        np.testing.assert_allclose(st["angular_velocity"], 0.0)
        assert abs(st["angle"] - ctrl.target) < tol
    # braking never exceeded the deceleration asked for (rates between calls)
    log = np.array(ctrl.log)
    after = log[log[:, 0] >= 0.05]
    dw = -np.diff(after[:, 2]) / np.diff(after[:, 0])
    # the last approach step sets rem / interval, which is below the braking curve
    assert np.all(dw[:-2] <= 60.0 * 1.05)


def test_controller_stop_orientation():
    sim = scenes.lottery_drum(n_balls=20, omega=0.0)
    phi = math.radians(100.0)
    ctrl = scenes.DrumController([(0.0, 6.0), (0.3, 6.0)], stop_orientation=phi,
                                 deceleration=30.0)
    _run_controller(ctrl, sim, duration=3.0)
    assert ctrl.stopped
    a = sim.wall_state(0)["angle"]
    assert (a - phi) % (2 * math.pi) == pytest.approx(0.0, abs=1e-9) or \
        (a - phi) % (2 * math.pi) == pytest.approx(2 * math.pi, abs=1e-9)
    # it stopped at the first such angle past the braking distance
    theta_end = 6.0 * 0.3
    assert theta_end + 36.0 / 60.0 - 1e-6 <= a <= theta_end + 36.0 / 60.0 + 2 * math.pi


def test_controller_stop_orientation_with_a_period():
    # a hexagonal drum looks the same every 60 degrees: stop at any flat-side-down pose
    sim = scenes.lottery_drum(n_balls=20, omega=0.0)
    P = math.pi / 3
    ctrl = scenes.DrumController([(0.0, 4.0), (0.2, 4.0)], stop_orientation=0.0,
                                 period=P, deceleration=20.0)
    _run_controller(ctrl, sim, duration=2.0)
    assert ctrl.stopped
    a = sim.wall_state(0)["angle"]
    k = a / P
    assert abs(k - round(k)) < 1e-9
    # the first such pose past the braking distance 16 / 40 = 0.4 rad
    assert 0.8 + 0.4 - 1e-6 <= a <= 0.8 + 0.4 + P


@pytest.mark.parametrize("kw, word", [
    ({"schedule": []}, "schedule"),
    ({"schedule": [(0.0, 1.0)], "period": 0.0}, "period"),
    ({"schedule": [(0.0, 1.0), (0.0, 2.0)]}, "increase"),
    ({"schedule": [(0.0, float("nan"))]}, "finite"),
    ({"schedule": [(0.0, 1.0)], "stop_angle": -1.0}, "stop_angle"),
    ({"schedule": [(0.0, 1.0)], "stop_angle": 1.0, "stop_orientation": 1.0}, "not both"),
    ({"schedule": [(0.0, 1.0)], "deceleration": 0.0}, "deceleration"),
])
def test_controller_bad_input(kw, word):
    with pytest.raises(ValueError, match=word):
        scenes.DrumController(**kw)


# ---------------------------------------------------------------------------------------
# the dense box
# ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("dense_box_cache")


#: larger spheres settle in fewer steps (dt ~ r, fall time ~ sqrt(r)): keeps these fast
R_TEST = 4.0e-3


@pytest.fixture(scope="module")
def box500(cache):
    return scenes.dense_box(500, radius=R_TEST, cache_dir=cache)


def _scale(sim):
    """The potential scale n m g d [J]."""
    return float(sim.masses.sum()) * 9.81 * 2.0 * float(np.median(sim.radii))


def test_dense_box_contacts_and_rest(box500):
    sim = box500
    assert sim.n == 500
    assert sim.law == "hertz"
    assert sim.materials[0].friction == 0.5
    assert sim.scene_info["settled"] and sim.scene_info["tiles"] == (1, 1)
    assert sim.scene_info["order"] == "morton"
    z = scenes.contacts_per_particle(sim)
    # about 6 in the bulk of a dense random packing; 500 spheres have many at the walls
    # and the free top (measured 5.3 here, 5.9 for n = 10^4)
    assert 4.8 <= z <= 6.5
    # inside the box
    lo, hi = sim.scene_info["box_lo"], sim.scene_info["box_hi"]
    r = sim.radii
    p = sim.positions
    assert np.all(p - r[:, None] >= lo - 0.05 * r[:, None])
    assert np.all(p + r[:, None] <= hi + 0.05 * r[:, None])
    # a dense bed: solid fraction up to the highest sphere top above 0.5 (0.55 measured;
    # the rough top surface and the walls lower it against the bulk's ~0.63)
    height = p[:, 2].max() + r[0]
    frac = r.size * 4.0 / 3.0 * math.pi * r[0] ** 3 / ((hi[0] - lo[0]) * (hi[1] - lo[1])
                                                       * height)
    assert frac > 0.5
    # at rest: velocities zero on return, and it stays nearly so. The rebuilt state has
    # lost the tangential springs of the settled contacts (the API cannot set them), so
    # it adjusts a little: KE ~ 3e-7 n m g d at the peak, speeds below 1 mm/s (measured)
    assert np.all(sim.velocities == 0.0)
    sim.run(steps=500, progress=False)
    e = sim.energies()
    assert (e["kinetic"] + e["rotational"]) < 2e-6 * _scale(sim)
    assert np.abs(sim.velocities).max() < 5e-3      # m/s
    assert scenes.contacts_per_particle(sim) == pytest.approx(z, abs=0.05)


def test_dense_box_cache_hit(box500, cache):
    f = scenes.dense_box_cache_file(500, radius=R_TEST, cache_dir=cache)
    assert f.exists() and f.parent == Path(cache)
    again = scenes.dense_box(500, radius=R_TEST, cache_dir=cache, order="none")
    assert again.scene_info["cached"]
    assert again.scene_info["cache_file"] == str(f)
    # the state of the cache file (order="none": as stored), and the same set of
    # positions as the first build's in Morton order
    with np.load(f) as z:
        np.testing.assert_array_equal(again.positions, z["positions"])
        o = scenes.morton_order(z["positions"], 2.0 * again.radii[0])
        np.testing.assert_array_equal(
            scenes.dense_box(500, radius=R_TEST, cache_dir=cache).positions,
            z["positions"][o])
    # another friction is another cache entry
    assert scenes.dense_box_cache_file(500, radius=R_TEST, friction=0.3,
                                       cache_dir=cache) != f


def test_dense_box_tiled_is_at_rest(cache):
    # block = 250 -> 2 x 2 mirrored tiles of 250
    sim = scenes.dense_box(1000, radius=R_TEST, block=250, cache_dir=cache)
    assert sim.n == 1000 and sim.scene_info["tiles"] == (2, 2)
    assert sim.scene_info["block_n"] == 250
    p0 = sim.positions
    z = scenes.contacts_per_particle(sim)
    assert 4.8 <= z <= 6.5
    # 500 steps of 0.2 Rayleigh times (the step this bound was sized with; dt="auto"
    # is smaller now that the critical step covers damping and dense packings)
    m = sim.materials[0]
    g = m.young / (2 * (1 + m.poisson))
    t_r = np.pi * sim.radii.min() * np.sqrt(m.density / g) / (0.1631 * m.poisson + 0.8766)
    sim.run(duration=500 * 0.2 * t_r, progress=False)
    e = sim.energies()
    # The settled block depends on round-off (a build that contracts other multiply-adds
    # settles another packing); over four builds the bed kept KE 6e-7 to 3.2e-6 n m g d
    # and moved at most 0.0015 to 0.017 r (the seams creep, see dense_box). The bounds
    # allow 3x that spread; a bed that slumps moves by a good fraction of r.
    assert (e["kinetic"] + e["rotational"]) < 1e-5 * _scale(sim)
    assert np.abs(sim.positions - p0).max() < 0.05 * sim.radii[0]


def test_tiling_choice():
    t = scenes._tiling
    assert t(500, 1000) == (1, 1)
    assert t(10 ** 5, 10 ** 4) == (5, 2)
    assert t(10 ** 6, 10 ** 4) == (10, 10)
    assert t(12000, 10 ** 4) == (2, 1)
    for n in (2001, 7000, 33333, 123456):
        tx, ty = t(n, 1000)
        assert tx * ty * 1000 >= n and ty <= tx <= 3 * ty


def test_morton_order_is_a_permutation_that_localises():
    rng = np.random.default_rng(3)
    p = rng.uniform(0.0, 1.0, (4000, 3))
    o = scenes.morton_order(p, 0.05)
    assert sorted(o.tolist()) == list(range(4000))
    # consecutive spheres are much closer in Morton order than in random order
    step = lambda q: np.median(np.linalg.norm(np.diff(q, axis=0), axis=1))  # noqa: E731
    assert step(p[o]) < 0.3 * step(p)
    with pytest.raises(ValueError, match="cell"):
        scenes.morton_order(p, 0.0)


def test_dense_box_frictionless_variant_shares_the_packing(box500, cache):
    sim = scenes.dense_box(500, radius=R_TEST, friction=0.0, packing_friction=0.5,
                           cache_dir=cache, order="none")
    assert sim.scene_info["cached"] and sim.materials[0].friction == 0.0
    assert sim.counts()["history_per_card"] in (0, 3)   # set at the first force phase
    sim.prepare()
    assert sim.counts()["history_per_card"] == 0       # no tangential history kept
    with np.load(scenes.dense_box_cache_file(500, radius=R_TEST, cache_dir=cache)) as z:
        np.testing.assert_array_equal(sim.positions, z["positions"])


def test_dense_box_unsettled_and_variants(cache):
    sim = scenes.dense_box(200, settle=False)
    assert not sim.scene_info["settled"] and sim.n == 200
    lin = scenes.dense_box(200, settle=False, law="linear", friction=0.0)
    assert lin.law == "linear" and lin.materials[0].friction == 0.0


@pytest.mark.parametrize("kw, word", [
    ({"n": 0}, "n"),
    ({"n": 100, "radius": 0.0}, "radius"),
    ({"n": 100, "friction": -0.1}, "friction"),
    ({"n": 100, "law": "hooke"}, "law"),
    ({"n": 100, "seed": -2}, "seed"),
    ({"n": 100, "block": 10}, "block"),
    ({"n": 20000, "settle": False}, "settle"),
    ({"n": 100, "order": "hilbert"}, "order"),
    ({"n": 100, "packing_friction": -1.0}, "packing_friction"),
])
def test_dense_box_bad_input(kw, word):
    with pytest.raises(ValueError, match=word):
        scenes.dense_box(**kw)


# ---------------------------------------------------------------------------------------
# the demo script
# ---------------------------------------------------------------------------------------

def test_lottery_example_quick(tmp_path):
    out = tmp_path / "lottery"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "lottery_drum.py"),
                           "--quick", "--out", str(out)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / "lottery.h5").is_file()
    assert (out / "lottery.xmf").is_file()
    assert len(list(out.glob("*.png"))) >= 1
    text = proc.stdout
    assert "Cundall number" in text
    assert "closure error" in text
    assert "drum stopped" in text
    assert str(out / "lottery_walls.xmf") in text
    # one frame per output interval of 0.05 s (none on neighbouring steps), and meshio
    # reads every ball and every wall vertex of every frame as the HDF5 file holds them
    from hidem.io import read_trajectory
    meshio = pytest.importorskip("meshio")
    tr = read_trajectory(out / "lottery.h5")
    n_frames = round(tr["time"][-1] / 0.05) + 1    # the nearest step may come just before
    assert tr["frames"] == n_frames and np.all(np.diff(tr["step"]) > 1)
    with meshio.xdmf.TimeSeriesReader(out / "lottery.xmf") as r:
        points, cells = r.read_points_cells()
        assert r.num_steps == tr["frames"] and len(points) == tr["radius"].size == 150
        for k in range(r.num_steps):
            t, pdata, _ = r.read_data(k)
            assert t == tr["time"][k]
            assert np.array_equal(pdata["position"], tr["position"][k])
            assert np.array_equal(pdata["velocity"], tr["velocity"][k])
    with meshio.xdmf.TimeSeriesReader(out / "lottery_walls.xmf") as r:
        r.read_points_cells()
        for k in range(r.num_steps):
            assert np.array_equal(r.read_data(k)[1]["position"], tr["walls"]["vertices"][k])


# ---------------------------------------------------------------------------------------
# the benchmark script (a smoke test: the JSON last line and its keys, no timings)
# ---------------------------------------------------------------------------------------

def test_cundall_bench_json_last_line(tmp_path):
    import json
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "cundall.py"), "--n", "300",
                           "--steps", "5", "--repeats", "2", "--cache-dir", str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("n", "steps", "seconds", "cundall_number", "peak_rss_bytes",
                "bytes_per_particle", "contacts_per_particle", "law", "regions",
                "bytes_per_card", "cards_per_particle"):
        assert key in d, key
    assert d["n"] == 300 and d["steps"] == 5 and d["law"] == "hertz" and d["regions"] == 1
    assert d["cundall_number"] > 0 and d["peak_rss_bytes"] > 0
    assert d["bytes_per_particle"] == pytest.approx(d["peak_rss_bytes"] / 300)
    assert 4.0 <= d["contacts_per_particle"] <= 6.5
    # the frictionless variant keeps no tangential history: smaller cards
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "cundall.py"), "--n", "300",
                           "--steps", "5", "--repeats", "1", "--frictionless", "--quiet",
                           "--cache-dir", str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    f = json.loads(proc.stdout.strip().splitlines()[-1])
    assert f["friction"] == 0.0 and f["rotation"] is False
    assert f["bytes_per_card"] < d["bytes_per_card"]
    assert f["contacts_per_particle"] == pytest.approx(d["contacts_per_particle"], abs=0.3)


def test_kernels_bench_json_last_line(tmp_path):
    """bench/kernels.py runs both pair kernels on one packing and reports them; the two
    trajectories agree to round-off (tests/test_contact_batch.py says why)."""
    import json
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "kernels.py"), "--n", "300",
                           "--steps", "10", "--repeats", "1", "--cache-dir", str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(d["cundall_number_cpu"]) == {"scalar", "batched"}
    assert all(v > 0 for v in d["cundall_number_cpu"].values())
    assert d["ratio_batched_over_scalar"] > 0
    assert d["max_position_difference_m"] < 1e-12
