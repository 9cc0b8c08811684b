"""The live view (hidem.view): what a frame holds, the steering requests and their
effect on the run, the drop-not-queue rule, the safety rules (loopback, no share URL),
and that a run without the view imports none of it. The page here is
``hidem.view.probe``, which speaks viser's websocket protocol as the browser does (the
real browser: tests/test_view_browser.py)."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import hidem
from hidem import scenes
from hidem.view import frames as fr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


import hidem.view as hv  # noqa: E402  (the light module: no web library)

needs_viser = pytest.mark.skipif(hv.available() is not None,
                                 reason="the view extra (viser) is not installed: "
                                        "pip install 'hidem[view]'")


# ---- a run without the view pays nothing --------------------------------------------------

def test_a_run_without_the_view_imports_none_of_it():
    code = (
        "import sys, hidem, hidem.cli\n"
        "sim = hidem.Simulation()\n"
        "m = sim.add_material(hidem.GLASS)\n"
        "sim.add_particles([[0, 0, 0], [0, 0, 0.0025]], 0.001, material=m)\n"
        "sim.run(steps=10, progress=False)\n"
        "a = sorted(k for k in sys.modules if k.split('.')[0] in ('viser', 'websockets',"
        " 'msgspec', 'zstandard') or k.startswith('hidem.view'))\n"
        "hidem.cli.build_parser()\n"
        "b = sorted(k for k in sys.modules if k.split('.')[0] in ('viser', 'websockets'))\n"
        "print(a, b)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    # the plain run: nothing of the view; the command line (which lists `hidem view`)
    # loads hidem.view's light module but no web library
    assert out == "[] []", out


# ---- frames ----------------------------------------------------------------------------

def test_decimation_is_a_fixed_sample_and_says_so():
    d = fr.Decimation.make(1000, 100)
    assert d.shown == 100 and len(np.unique(d.keep)) == 100
    assert np.all(np.diff(d.keep) > 0)
    assert np.array_equal(d.keep, fr.Decimation.make(1000, 100).keep)   # no flicker
    assert "100 of 1,000" in d.note()
    full = fr.Decimation.make(100, 100)
    assert full.keep is None and full.note() == ""
    a = np.arange(1000.0)
    assert np.array_equal(d.take(a), a[d.keep])


def test_colours_map_the_field_range_onto_the_table():
    lut = fr.colour_lut("viridis")
    v = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 3.0, 0.0]])   # speeds 5, 1, 3
    dec = fr.Decimation.make(3, 10)
    cl = fr.RadiusClasses.make(np.full(3, 0.01))
    clouds, (lo, hi) = fr.encode_particles(np.zeros((3, 3)), v, "speed", dec, cl, lut)
    assert (lo, hi) == (1.0, 5.0)
    pts, rgb, diameter = clouds[0]
    assert pts.dtype == np.float32 and rgb.dtype == np.uint8 and diameter == 0.02
    # 5 -> the top of the table, 1 -> the bottom, 3 -> the middle: (3-1)/(5-1)*255 = 127.5
    assert np.array_equal(rgb[0], lut[255]) and np.array_equal(rgb[1], lut[0])
    assert np.array_equal(rgb[2], lut[127])
    one, _ = fr.colours(np.full(4, 2.0), lut)         # one value: the middle colour
    assert np.array_equal(one, np.repeat(lut[127:128], 4, axis=0))
    mats, _ = fr.colours(np.array([0, 1, 10]), lut, categorical=True)
    assert np.array_equal(mats[0], mats[2]) and not np.array_equal(mats[0], mats[1])


def _reference_frame(pos, field, dec, classes, lut, limits=None):
    """The frame computed plainly in NumPy (float64), class by class, for comparing."""
    shown = np.arange(dec.shown) if classes.index is None else None
    sel = [shown] if classes.index is None else classes.index
    keep = np.arange(len(pos)) if dec.keep is None else dec.keep
    idx = np.concatenate([keep[i] for i in sel])
    f = np.asarray(field, float)
    s = np.sqrt(f[:, 0] ** 2 + f[:, 1] ** 2 + f[:, 2] ** 2) if f.ndim == 2 else f
    s = s[idx]
    fin = np.isfinite(s)
    lo, hi = (s[fin].min(), s[fin].max()) if limits is None else limits
    q = np.where(fin, np.clip((s - lo) * (255.0 / (hi - lo)), 0.0, 255.0), 0.0)
    return pos[idx].astype(np.float32), q, lut[q.astype(int)], (lo, hi)


@pytest.mark.parametrize("kind", ["speed", "scalar", "fixed limits"])
def test_core_encoding_matches_a_plain_numpy_frame(kind):
    """The core's one-pass gather (hd_frame_encode) against the frame computed plainly:
    the same particles in the same class order, float32 positions equal, the same
    colour entry except where the scaled value sits within 1e-9 of an entry's edge
    (where a fused multiply-add may round the other way), non-finite values the lowest
    entry."""
    rng = np.random.default_rng(3)
    n = 5000
    pos = rng.random((n, 3))
    field = rng.standard_normal((n, 3)) if kind != "scalar" else rng.random(n) * 7.0
    field[17] = np.nan
    lut = fr.colour_lut("viridis")
    dec = fr.Decimation.make(n, 1200)
    cl = fr.RadiusClasses.make(dec.take(rng.uniform(1e-3, 4e-3, n)))
    limits = (0.5, 2.0) if kind == "fixed limits" else None
    clouds, lim = fr.encode_particles(pos, field, "speed" if kind != "scalar" else "id",
                                      dec, cl, lut, limits=limits)
    pts, q, rgb, ref_lim = _reference_frame(pos, field, dec, cl, lut, limits)
    assert np.allclose(lim, ref_lim, rtol=0, atol=0)
    got_pts = np.concatenate([c[0] for c in clouds])
    got_rgb = np.concatenate([c[1] for c in clouds])
    assert got_pts.dtype == np.float32 and got_rgb.dtype == np.uint8
    assert np.array_equal(got_pts, pts)
    edge = np.abs(q - np.round(q)) < 1e-9
    assert np.array_equal(got_rgb[~edge], rgb[~edge])
    assert [len(c[0]) for c in clouds] == [len(i) for i in cl.index]


def test_radius_classes_split_sizes_and_keep_every_particle_once():
    r = np.array([1e-3, 2e-3, 1e-3, 2e-3, 1.001e-3])
    cl = fr.RadiusClasses.make(r)
    assert len(cl.radius) == 2
    assert np.array_equal(np.sort(np.concatenate(cl.index)), np.arange(5))
    for idx, rad in zip(cl.index, cl.radius):
        assert np.allclose(r[idx], rad, rtol=0.01)
    clouds = fr.encode_points(np.arange(15.0).reshape(5, 3), np.zeros((5, 3), np.uint8),
                              fr.Decimation.make(5, 10), cl)
    assert sorted(round(c[2], 6) for c in clouds) == [0.002, 0.004]
    assert fr.RadiusClasses.make(np.full(4, 1e-3)).index is None


def _area(v, f):
    a = v[f[:, 1]] - v[f[:, 0]]
    b = v[f[:, 2]] - v[f[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(a, b), axis=1).sum()


def test_wall_meshes_have_the_walls_geometry():
    sim = hidem.Simulation()
    sim.add_walls([hidem.Polygon([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]]),
                   hidem.Plane((0, 0, 0.5), (0, 0, 1)),
                   hidem.Cylinder((0, 0, 0), (0, 0, 1), 0.5, half_length=1.0),
                   hidem.Sphere((1, 1, 1), 0.25)])
    st = [sim.wall_state(i) for i in range(4)]
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([3.0, 2.0, 2.0])
    v, f = fr.wall_mesh(st[0], lo, hi)
    assert math.isclose(_area(v, f), 2.0, rel_tol=1e-12)          # the 2 x 1 rectangle
    v, f = fr.wall_mesh(st[1], lo, hi)
    assert math.isclose(_area(v, f), 4.0 * 3.0, rel_tol=1e-12)    # the box's cut at z=0.5
    assert np.allclose(v[:, 2], 0.5)
    v, f = fr.wall_mesh(st[2], lo, hi)
    assert np.allclose(np.hypot(v[:, 0], v[:, 1]), 0.5) and np.allclose(abs(v[:, 2]), 1.0)
    # 48 flat facets of the tube: 2 pi r h * sin(pi/48)/(pi/48)
    seg = 48
    assert math.isclose(_area(v, f), 2 * 0.5 * 2.0 * seg * math.sin(math.pi / seg),
                        rel_tol=1e-9)
    v, f = fr.wall_mesh(st[3], lo, hi)
    assert np.allclose(np.linalg.norm(v - 1.0, axis=1), 0.25)
    allv, allf = fr.walls_mesh(st, lo, hi)
    assert allf.max() == len(allv) - 1 and allv.dtype == np.float32


# ---- the server: arguments, safety ------------------------------------------------------

@needs_viser
def test_bad_arguments_are_refused_before_anything_starts():
    sim = scenes.lottery_drum(n_balls=20)
    port = free_port()
    for kw, word in (({"every": 0}, "every"), ({"host": ""}, "host"),
                     ({"max_points": 0}, "max_points"), ({"colour": "heat"}, "colour"),
                     ({"port": 70000}, "port"), ({"fields": {"speed": len}}, "built-in"),
                     ({"max_fps": -1}, "max_fps")):
        with pytest.raises(ValueError, match=word):
            hv.serve(sim, **({"port": port, "verbose": False} | kw))
    with pytest.raises(ValueError, match="Simulation"):
        hv.serve(object(), port=port)
    # nothing was attached and nothing listens on the port
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
    res = sim.run(steps=5, progress=False)
    assert res["steps"] == 5


@needs_viser
def test_loopback_by_default_and_never_a_share_url():
    from viser import _messages
    sim = scenes.lottery_drum(n_balls=20)
    view = hv.serve(sim, port=free_port(), verbose=False)
    try:
        assert view.host == "127.0.0.1" and view.url.startswith("http://127.0.0.1:")
        handlers = view.server._websock_server._incoming_handlers
        assert _messages.ShareUrlRequest not in handlers
        with pytest.raises(RuntimeError, match="never opens a public share URL"):
            view.server.request_share_url()
        # and the port is not reachable on another address of this machine
        ip = socket.gethostbyname(socket.gethostname())
        if not ip.startswith("127."):
            with socket.socket() as s:
                s.settimeout(2)
                assert s.connect_ex((ip, view.port)) != 0
    finally:
        view.close()


# ---- steering through the page's protocol -----------------------------------------------

@pytest.fixture
def drum_view():
    sim = scenes.lottery_drum(n_balls=150, omega=2.0)
    sim.skin = sim.scene_info["ball_radius"]
    view = hv.serve(sim, every=20, port=free_port(), verbose=False)
    yield sim, view
    view.close()
    sim.close()


@needs_viser
def test_page_pause_single_step_and_resume(drum_view):
    from hidem.view.probe import Probe
    sim, view = drum_view
    seen = {}
    steps = []

    def page():
        p = Probe(view.url)
        try:
            assert p.wait_for_text("**PAUSED**", 30)
            s1 = steps[-1] if steps else 0
            time.sleep(0.5)
            seen["held"] = (s1, steps[-1] if steps else 0)
            p.click("Single step")
            time.sleep(1.0)
            seen["stepped"] = steps[-1]
            p.click("Pause")                       # the button now says Resume
            assert p.wait_for_text("**running**", 30)
            time.sleep(0.5)
            seen["resumed"] = steps[-1]
            p.click("Stop the run")
        finally:
            p.close()

    view.request("pause")                          # held at the view's first call
    sim.attach(lambda s: steps.append(s.step), every=1)
    th = threading.Thread(target=page)
    th.start()
    res = sim.run(steps=10**7, progress=False)
    th.join()
    s1, s2 = seen["held"]
    # held at the view's first call (step 1, before the recorder attached after it has
    # seen any step): no step while paused, exactly one for "Single step" (held again at
    # step 2, the recorder has seen 1), then on until "Stop the run"
    assert s1 == s2 == 0, seen
    assert seen["stepped"] == 1, seen
    assert seen["resumed"] > 1 and res["steps"] < 10**7
    assert view.stats["commands"] >= 4


@needs_viser
def test_requests_change_the_run_at_the_next_chunk(drum_view, tmp_path):
    from hidem.view.probe import Probe
    sim, view = drum_view
    view.out = tmp_path
    page = Probe(view.url)                         # frames are read only for a page
    assert view.wait_for_page(30)
    view.request("gravity", (0.0, 1.0, -5.0))
    view.request("wall_motion", (0, (0.0, 0.0, 0.0), (1.5, 0.0, 0.0)))
    view.request("dt_fraction", 0.1)
    view.request("dt_fraction", 2.0)               # above the critical step: refused
    view.request("checkpoint")
    view.request("record", True)
    view.fields["bad"] = lambda s: np.zeros(3)       # a scene field of the wrong length
    view.request("colour", "bad")
    sim.run(steps=125, progress=False)             # the requests taken at step 1
    view.request("record", False)
    sim.run(steps=20, progress=False)
    page.close()
    assert np.allclose(sim.gravity, (0.0, 1.0, -5.0))
    assert np.allclose(sim.wall_state(0)["angular_velocity"], (1.5, 0, 0))
    f, dtc, dt = view.stats["dt"]                  # 0.1 of the critical step then
    assert f == 0.1 and dt == 0.1 * dtc and sim.dt == dt
    assert any("dt_fraction = 2.0 refused" in e for e in view.stats["errors"])
    # the failing field was reported and the view went back to speed; the run went on
    assert any("colour field 'bad' failed" in e for e in view.stats["errors"])
    assert view._colour == "speed" and sim.step == 145
    chk = sorted(tmp_path.glob("view_step*.chk"))
    assert len(chk) == 1 and chk[0].name == "view_step1.chk"
    back = hidem.Simulation.restart(chk[0])
    assert back.step == 1 and back.n == sim.n
    back.close()
    rec = sorted(tmp_path.glob("view_record_step*.h5"))
    assert len(rec) == 1
    from hidem.io.hdf5 import trajectory_info
    info = trajectory_info(rec[0])
    # frame 0 at step 1, then every 20 steps from 20 to 120, then stopped (the view,
    # called before the recorder, ends it by step 140 at the latest: no frame at 140)
    assert info["frames"] == 7 and info["particles"] == sim.n


@needs_viser
def test_drum_controls_spin_and_stop_the_drum(drum_view):
    sim, view = drum_view
    ctrl = scenes.DrumController([(0.0, 2.0)]).attach(sim, every=10)
    sim.run(steps=20, progress=False)
    # what the page's number input does: set the spin at the next chunk, and take the
    # drum from the schedule
    view.drum_spin_to(4.0)
    sim.run(steps=40, progress=False)
    w = sim.wall_state(0)["angular_velocity"]
    assert np.allclose(w, (4.0, 0, 0)), w
    assert all(np.allclose(sim.wall_state(i)["angular_velocity"], w)
               for i in sim.scene_info["drum_walls"])
    assert ctrl._obs not in sim._observers        # the schedule no longer drives it
    view.drum_spin_to(0.0)                         # "Stop the drum"
    with pytest.raises(ValueError, match="drum spin"):
        view.drum_spin_to(float("nan"))
    sim.run(steps=40, progress=False)
    assert np.allclose(sim.wall_state(0)["angular_velocity"], 0.0)


@needs_viser
def test_a_slow_page_gets_fewer_frames_and_the_run_is_not_held(drum_view):
    from hidem.view.probe import Probe
    sim, view = drum_view
    view.every = 1
    view.max_fps = 1000.0
    slow = Probe(view.url, slow=0.5)
    try:
        assert view.wait_for_page(30)
        t0 = time.perf_counter()
        res = sim.run(steps=4000, progress=False)
        wall = time.perf_counter() - t0
    finally:
        slow.close()
    st = view.stats
    # queued for a page that takes a websocket message per 0.5 s, the frames due would
    # hold the run for 0.5 s each; frames were dropped instead and the run went on at
    # its own speed. (Which rule dropped them depends on the machine: these frames of
    # 150 balls are small enough for the sockets' buffers to take many before the page
    # is seen behind; bench/view.py shows the page rule with frames of 1e5 points.)
    assert res["steps"] == 4000
    assert st["frames_dropped"] > 0
    assert wall < 0.5 * (st["frames_sent"] + st["frames_dropped"])


@needs_viser
def test_closing_the_page_mid_run_lets_the_run_finish(drum_view):
    from hidem.view.probe import Probe
    sim, view = drum_view
    p = Probe(view.url)
    assert view.wait_for_page(30)

    def close_soon(s):
        if s.step == 200:
            p.close()
    sim.attach(close_soon, every=100)
    res = sim.run(steps=1000, progress=False)
    assert res["steps"] == 1000 and sim.step == 1000
    t_end = time.monotonic() + 10
    while view.server.get_clients() and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not view.server.get_clients()


@needs_viser
def test_the_hidem_view_command(capsys, tmp_path):
    from hidem.cli import build_parser, main
    assert "view" in build_parser().format_help()
    assert main(["view", str(tmp_path / "none.chk")]) == 1
    assert "give lottery_drum, dense_box or an existing checkpoint" in capsys.readouterr().err
    # a short run served with no page: it runs to its end and the server is stopped
    port = free_port()
    assert main(["view", "lottery_drum", "--n", "50", "--duration", "0.002", "--port",
                 str(port), "--out", str(tmp_path)]) == 0
    assert "run ended at t = 0.002" in capsys.readouterr().out
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


# ---- ending a chunk early (Simulation.yield_chunk, what a click does) ------------------

def test_yield_chunk_ends_the_chunk_at_once_and_leaves_the_bits_unchanged():
    """Another thread asks the run to yield many times: the observer is called at steps
    that are not its own (the chunk ended early), and positions and velocities after
    400 steps are bit for bit those of the same run without it (a shorter chunk is the
    same steps: sim_advance's contract)."""
    from hidem import scenes
    # poured, not settled: nothing cached, and the same start for both
    a, b = scenes.dense_box(2000, settle=False), scenes.dense_box(2000, settle=False)
    a.run(steps=400, progress=False)
    seen = []
    obs = b.attach(lambda s: seen.append(s.step), every=10**6)
    done = threading.Event()

    def nag():
        while not done.is_set():
            b.yield_chunk(obs)
            time.sleep(0.002)
    th = threading.Thread(target=nag)
    th.start()
    try:
        b.run(steps=400, progress=False, chunk=400)
    finally:
        done.set()
        th.join()
    assert seen and all(0 < s < 400 for s in seen[:-1]), seen
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
    assert a.step == b.step == 400


def test_yield_chunk_before_a_run_is_taken_after_its_first_step():
    from hidem import scenes
    sim = scenes.dense_box(500, settle=False)
    seen = []
    obs = sim.attach(lambda s: seen.append(s.step), every=1000)
    sim.yield_chunk(obs)
    sim.run(steps=20, progress=False)
    assert seen == [1], seen
    other = sim.attach(lambda s: None, every=5)
    sim.detach(other)
    with pytest.raises(ValueError, match="not attached"):
        sim.yield_chunk(other)
