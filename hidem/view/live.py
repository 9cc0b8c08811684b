"""The live view: a viser web server, the page's controls, and the observer that feeds
and steers the run (see ``hidem.view`` for the user's side, docs/view.md for the why).

Threads. The simulation is touched only by the observer, in the thread that runs
``sim.run`` (the core is not thread-safe). The page's controls run on viser's threads
and only put requests into a queue, which the observer applies at its next call (the
next chunk). The observer copies the state a frame needs and hands it to one sender
thread through a one-frame mailbox; while the sender is still busy with the previous
frame, or a connected page has not taken it yet, the new frame is dropped, never
queued. With no page connected no frame is read at all.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time as _time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

import viser

from .. import _checks as chk
from ..simulation import AUTO_DT_FRACTION, Simulation
from . import frames as fr

__all__ = ["LiveView", "LOOPBACK", "detach_now"]

#: host names that reach this machine only
LOOPBACK = ("127.0.0.1", "localhost", "::1")



def detach_now(sim: Simulation, observer) -> None:
    """Detach ``observer`` from ``sim`` so that it is not called again, not even later in
    the pass of observers under way (``run`` walks a copy of the list)."""
    if observer in sim._observers:
        sim.detach(observer)
    observer.next_step = -1


class LiveView:
    """A browser page that shows ``sim`` while it runs and steers it between chunks.

    Made by ``hidem.view.serve`` (see there for the arguments). Attributes: ``url``,
    ``port``, ``host``, ``every`` [steps], ``max_points``, ``stats`` (frames_sent,
    frames_dropped (of them frames_dropped_page: a page had not taken the last one yet),
    frames_skipped_no_page, observer_s (wall time in the run's thread, pauses excluded),
    sender_cpu_s (CPU time of the sender thread), dt (the last dt_fraction applied: fraction, critical_dt [s],
    dt [s]), commands, errors, latency_ms: request to applied, roundtrip_ms: request to
    the frame that shows it handed to the page).
    ``request(name, value)`` is what the page's controls call; a script may call it too.
    """

    def __init__(self, sim: Simulation, every: int = 100, port: int = 8080,
                 host: str = "127.0.0.1", max_points: int = 1_000_000,
                 fields: Optional[dict] = None, out="hidem_view", max_fps: float = 20.0,
                 colour: str = "speed", verbose: bool = True):
        if not isinstance(sim, Simulation):
            raise ValueError(f"serve needs a hidem.Simulation, got {type(sim).__name__}")
        self.every = chk.integer("every", every, lo=1, unit="steps")
        port = chk.integer("port", port, lo=1, hi=65535)
        if not (isinstance(host, str) and host):
            raise ValueError(f"host = {host!r}: give a host name or address, e.g. '127.0.0.1'")
        self.max_points = chk.integer("max_points", max_points, lo=1)
        self.max_fps = chk.real("max_fps", max_fps, lo=0, lo_open=True, unit="1/s")
        fields = dict(fields or {})
        for k, f in fields.items():
            if not (isinstance(k, str) and callable(f)):
                raise ValueError(f"fields: {k!r} -> {f!r}: give name -> fn(sim) returning "
                                 f"{sim.n} values")
            if k in fr.COLOUR_FIELDS:
                raise ValueError(f"fields: {k!r} is a built-in colour field "
                                 f"({', '.join(fr.COLOUR_FIELDS)}); name yours otherwise")
        self.fields = fields
        allowed = list(fr.COLOUR_FIELDS) + list(fields)
        if colour not in allowed:
            raise ValueError(f"colour = {colour!r}: use one of {allowed}")
        self.out = chk.path_arg("out", out)
        self.sim = sim
        self.host = host
        self.verbose = bool(verbose)
        self.stats = {"frames_sent": 0, "frames_dropped": 0, "frames_dropped_page": 0,
                      "frames_skipped_no_page": 0, "dt": None, "observer_s": 0.0,
                      "sender_cpu_s": 0.0,
                      "commands": 0, "errors": [], "latency_ms": [], "roundtrip_ms": []}
        self._colour = colour
        self._requests: queue.Queue = queue.Queue()
        self._paused = False
        self._single = False
        self._stop_requested = False
        self._closed = False
        self._recorder = None
        self._last_frame_step = None
        self._last_frame_wall = 0.0
        self._force_frame = True
        self._rate = None                      # measured steps per wall second
        self._last_call = None
        self._paused_here = False
        self._cundall = float("nan")
        self._particles_key = None
        self._dec = None
        self._classes = None
        self._static = {}
        self._order = None
        self._box = None
        self._pending_roundtrips: list = []
        self._cv = threading.Condition()
        self._mailbox = None
        self._busy = False
        self._mark = -1                        # last message id of the last frame sent
        self._clouds: list = []
        self._walls_handle = None
        self._walls_nfaces = -1

        if host not in LOOPBACK:
            print(f"hidem.view: serving on {host}:{port}, NOT only this machine: anyone who "
                  f"can reach it can watch and steer this run", file=sys.stderr)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._no_share()
        self.port = int(self.server.get_port())
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        self.url = f"http://{shown}:{self.port}"
        self._build_gui()
        self._aim_camera()
        # first called after one step (the first frame), then every ``every`` steps; a
        # click ends the chunk under way at once (Simulation.yield_chunk)
        self._observer = sim.attach(self._observe, every=1)
        self._sender = threading.Thread(target=self._send_loop, name="hidem-view-sender",
                                        daemon=True)
        self._sender.start()
        if self.verbose:
            print(f"hidem.view: open {self.url} in a browser (over SSH: ssh -L "
                  f"{self.port}:localhost:{self.port} host, then the same address)",
                  flush=True)

    # ---- safety -----------------------------------------------------------------
    def _no_share(self) -> None:
        """viser can open a public tunnel (a 'share URL') when asked by the page or the
        script: the page's button is hidden, the server's handlers for it removed, and
        the method replaced by one that refuses."""
        from viser import _messages  # noqa: PLC0415
        ws = self.server._websock_server
        for m in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
            if m in ws._incoming_handlers:
                ws.unregister_handler(m)

        def refuse(*a, **k):
            raise RuntimeError("hidem.view never opens a public share URL or tunnel; use "
                               "an SSH tunnel (ssh -L) to reach the page from elsewhere")
        self.server.request_share_url = refuse
        self.server.gui.configure_theme(show_share_button=False, control_width="medium")

    def _aim_camera(self) -> None:
        """Point the page's first camera at the scene: its box's centre, from a distance
        that shows all of it (the user orbits, zooms and pans from there)."""
        sim = self.sim
        walls = [sim.wall_state(i) for i in range(sim.n_walls)]
        pos = sim.positions if sim.n else np.zeros((0, 3))
        lo, hi = fr.scene_box(pos, sim.radii if sim.n else np.zeros(0), walls)
        centre = 0.5 * (lo + hi)
        size = max(float(np.linalg.norm(hi - lo)), 1e-9)
        d = np.asarray(getattr(self, "camera_direction", (0.35, -1.0, 0.45)), dtype=float)
        d /= np.linalg.norm(d)
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + 1.1 * size * d)

    # ---- the page's controls ----------------------------------------------------------
    def _build_gui(self) -> None:
        g = self.server.gui
        sim = self.sim
        with g.add_folder("Run"):
            self.status = g.add_markdown("starting ...")
            self.note = g.add_markdown("")
            self.pause_button = g.add_button("Pause")
            self.step_button = g.add_button("Single step")
            self.stop_button = g.add_button("Stop the run", color="red")
        self.pause_button.on_click(
            lambda e: self.request("resume" if self._paused else "pause"))
        self.step_button.on_click(lambda e: self.request("step"))
        self.stop_button.on_click(lambda e: self.request("stop"))
        from . import scene_controls  # noqa: PLC0415
        hook = scene_controls.get((getattr(sim, "scene_info", None) or {}).get("name"))
        if hook is not None:             # the scene's own controls come next
            hook(self)
        with g.add_folder("Colour"):
            opts = [fr.COLOUR_FIELDS[k] for k in fr.COLOUR_FIELDS] + list(self.fields)
            self._label_to_field = dict(zip(opts, list(fr.COLOUR_FIELDS) + list(self.fields)))
            inv = {v: k for k, v in self._label_to_field.items()}
            self.colour_menu = g.add_dropdown("colour by", opts, initial_value=inv[self._colour])
            self.legend = g.add_markdown("")
        self.colour_menu.on_update(
            lambda e: self.request("colour", self._label_to_field[self.colour_menu.value]))
        with g.add_folder("Gravity", expand_by_default=False):
            self.gravity_in = g.add_vector3("g [m/s^2]", tuple(float(x) for x in sim.gravity),
                                            step=0.01)
            b = g.add_button("Apply gravity")
        b.on_click(lambda e: self.request("gravity", tuple(self.gravity_in.value)))
        if sim.n_walls:
            with g.add_folder("Walls", expand_by_default=False):
                names = [f"{i}: {w['kind']}" for i, w in
                         ((i, sim.wall_state(i)) for i in range(sim.n_walls))]
                self.wall_menu = g.add_dropdown("wall", names, initial_value=names[0])
                self.wall_v = g.add_vector3("velocity [m/s]", (0.0, 0.0, 0.0), step=0.01)
                self.wall_w = g.add_vector3("angular velocity [rad/s]", (0.0, 0.0, 0.0),
                                            step=0.01)
                b = g.add_button("Apply wall motion")
            b.on_click(lambda e: self.request(
                "wall_motion", (int(self.wall_menu.value.split(":")[0]),
                                tuple(self.wall_v.value), tuple(self.wall_w.value))))
        with g.add_folder("Time step", expand_by_default=False):
            self.dt_slider = g.add_slider("dt / critical dt", min=0.01, max=1.0, step=0.01,
                                          initial_value=AUTO_DT_FRACTION)
            b = g.add_button("Apply dt")
        b.on_click(lambda e: self.request("dt_fraction", float(self.dt_slider.value)))
        with g.add_folder("Output", expand_by_default=False):
            b1 = g.add_button("Checkpoint now")
            self.record_box = g.add_checkbox("record frames (HDF5)", False)
            self.output_note = g.add_markdown("")
        b1.on_click(lambda e: self.request("checkpoint"))
        self.record_box.on_update(lambda e: self.request("record", bool(self.record_box.value)))

    # ---- requests (any thread) ---------------------------------------------------------
    def request(self, name: str, value=None) -> None:
        """Ask for a change at the next chunk. ``name``: pause, resume, step, stop,
        colour (a field name), gravity ((3,) [m/s^2]), wall_motion ((index, velocity
        [m/s], angular velocity [rad/s])), dt_fraction (of critical_dt, 0 < f <= 1),
        checkpoint, record (bool), call (fn(sim), for scene controls). Safe from any
        thread; checked when applied (a refused value is shown on the page and the run
        goes on)."""
        known = ("pause", "resume", "step", "stop", "colour", "gravity", "wall_motion",
                 "dt_fraction", "checkpoint", "record", "call")
        if name not in known:
            raise ValueError(f"request {name!r}: use one of {', '.join(known)}")
        with self._cv:
            self._requests.put((name, value, _time.perf_counter()))
            self._cv.notify_all()
        self._nudge()

    def _nudge(self) -> None:
        """End the run's chunk under way after its present step, so that a request is
        taken at once rather than at the next frame (not while held by a pause: the
        held observer takes it)."""
        obs = self._observer
        if self._paused_here or self._closed or obs not in self.sim._observers:
            return
        try:
            self.sim.yield_chunk(obs)
        except Exception:           # a closed simulation: the request waits, as before
            pass

    def at_next_chunk(self, fn: Callable) -> None:
        """Call ``fn(sim)`` at the next chunk, in the run's thread (for scene controls)."""
        if not callable(fn):
            raise ValueError(f"at_next_chunk: fn = {fn!r} is not callable")
        self.request("call", fn)

    @property
    def paused(self) -> bool:
        """Whether the run is held by the page's pause."""
        return self._paused

    # ---- the observer (the run's thread) -----------------------------------------------
    def _apply(self, sim: Simulation) -> None:
        while True:
            try:
                name, value, t0 = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                self._apply_one(sim, name, value)
            except Exception as e:       # a refused steering value must not end the run
                msg = f"{name} = {value!r} refused: {e}"
                self.stats["errors"].append(msg)
                self.note.content = f"**{msg}**"
                print(f"hidem.view: {msg}", file=sys.stderr)
            t1 = _time.perf_counter()
            self.stats["commands"] += 1
            self.stats["latency_ms"].append(1e3 * (t1 - t0))
            self._pending_roundtrips.append(t0)
            self._force_frame = True

    def _apply_one(self, sim: Simulation, name: str, value) -> None:
        if name == "pause":
            self._paused = True
        elif name == "resume":
            self._paused = False
            self._single = False
        elif name == "step":
            self._paused = True
            self._single = True
        elif name == "stop":
            self._stop_requested = True
            self._paused = False
            sim.stop()
        elif name == "colour":
            if value not in fr.COLOUR_FIELDS and value not in self.fields:
                raise ValueError(f"use one of {list(fr.COLOUR_FIELDS) + list(self.fields)}")
            self._colour = value
        elif name == "gravity":
            sim.gravity = value
        elif name == "wall_motion":
            i, v, w = value
            sim.set_wall_motion(i, velocity=v, angular_velocity=w)
        elif name == "dt_fraction":
            f = chk.real("dt fraction", value, lo=0, hi=1.0, lo_open=True)
            dtc = sim.critical_dt
            if not math.isfinite(dtc):
                raise ValueError("the critical step is not defined (no particles)")
            sim.dt = f * dtc
            self.stats["dt"] = (f, dtc, sim.dt)
        elif name == "checkpoint":
            self.out.mkdir(parents=True, exist_ok=True)
            path = self.out / f"view_step{sim.step}.chk"
            sim.checkpoint(path)
            self.output_note.content = f"checkpoint written: {path}"
        elif name == "record":
            self._set_recording(sim, bool(value))
        elif name == "call":
            value(sim)

    def _set_recording(self, sim: Simulation, on: bool) -> None:
        if on and self._recorder is None:
            self.out.mkdir(parents=True, exist_ok=True)
            path = self.out / f"view_record_step{sim.step}.h5"
            w = sim.output(path, every=self.every, fields=("position", "velocity"))
            # attached during a run: due from the next multiple of every on
            w.observer.next_step = (sim.step // self.every + 1) * self.every
            self._recorder = w
            self.output_note.content = f"recording every {self.every} steps to {path}"
        elif not on and self._recorder is not None:
            w, self._recorder = self._recorder, None
            detach_now(sim, w.observer)
            w.close()
            self.output_note.content = f"recorded {w.frames} frames to {w.path}"

    def _observe(self, sim: Simulation) -> None:
        now = _time.perf_counter()
        step = sim.step
        # the rate from call to call, the view's own time included
        if self._last_call is not None and step > self._last_call[0]:
            dstep, dwall = step - self._last_call[0], now - self._last_call[1]
            if dwall > 0:
                r = dstep / dwall
                self._rate = r if self._rate is None else 0.7 * self._rate + 0.3 * r
                self._cundall = sim.n * self._rate
        self._last_call = (step, now)
        self._apply(sim)
        self._maybe_frame(sim, now)
        if self._single:
            # the single step is taken: hold again
            self._single = False
            self._paused = True
        self._paused_here = self._paused
        self.stats["observer_s"] += _time.perf_counter() - now
        while self._paused and not self._stop_requested and not self._closed:
            with self._cv:
                if self._requests.empty():
                    self._cv.wait(0.1)
            self._apply(sim)
            self._maybe_frame(sim, _time.perf_counter())
            if self._single:
                break
        # the next call: one step for a single step, or while a frame a click asked for
        # waits for the sender or the page; else the next frame's (a click in between
        # ends the chunk at once: _nudge)
        waiting = self._force_frame and bool(self.server.get_clients())
        self._observer.every = 1 if (self._single or waiting) else self.every
        if self._paused_here:
            self._last_call = (sim.step, _time.perf_counter())   # a pause is not a rate
        self._paused_here = False          # running again: a click must end the chunk

    def _page_busy(self) -> bool:
        """Whether a connected page has not yet taken the last frame sent (viser's
        per-connection cursor into its message buffer)."""
        buf = getattr(self.server._websock_server, "_broadcast_buffer", None)
        cursors = getattr(buf, "generator_cursors", None)
        if not cursors:
            return False
        return any(c < self._mark for c in list(cursors.values()))

    def _maybe_frame(self, sim: Simulation, now: float) -> None:
        step = sim.step
        due = self._force_frame or self._last_frame_step is None or \
            step - self._last_frame_step >= self.every
        if not due or (not self._force_frame and now - self._last_frame_wall < 1.0 / self.max_fps):
            return
        if not self.server.get_clients():
            self.stats["frames_skipped_no_page"] += 1
            self._last_frame_step = step
            self._pending_roundtrips.clear()
            return
        with self._cv:
            busy = self._busy or self._mailbox is not None
        behind = not busy and self._page_busy()
        if busy or behind:
            self.stats["frames_dropped"] += 1
            self.stats["frames_dropped_page"] += int(behind)
            return                       # dropped: the frame after it shows the newer state
        try:
            frame = self._read(sim)
        except Exception as e:           # a scene's colour field that fails: not the run
            msg = f"colour field {self._colour!r} failed at step {step}: {e}; back to speed"
            self.stats["errors"].append(msg)
            self.note.content = f"**{msg}**"
            print(f"hidem.view: {msg}", file=sys.stderr)
            self._colour = "speed"
            return
        with self._cv:
            self._mailbox = frame
            self._busy = True
            self._cv.notify_all()
        self._force_frame = False
        self._last_frame_step = step
        self._last_frame_wall = now

    def _read(self, sim: Simulation) -> dict:
        """Copies of what one frame needs (the only place the sender's data comes from)."""
        key = (sim.n, getattr(sim, "_particles_version", None))
        if key != self._particles_key:
            self._particles_key = key
            r = sim.radii
            self._dec = fr.Decimation.make(sim.n, self.max_points)
            self._classes = fr.RadiusClasses.make(self._dec.take(r))
            self._order = fr.frame_order(self._dec, self._classes)
            self._static = {"material": sim.material_indices, "id": sim.ids}
            self._box = None
            self._radii = r
        pos = sim.positions
        walls = [sim.wall_state(i) for i in range(sim.n_walls)]
        if self._box is None:
            self._box = fr.scene_box(pos, self._radii, walls)
        c = self._colour
        if c == "speed":
            field = sim.velocities
        elif c == "force":
            field = sim.forces
        elif c in self._static:
            field = self._static[c]
        else:
            vals = np.asarray(self.fields[c](sim), dtype=float).reshape(-1)
            if vals.shape != (sim.n,):
                raise ValueError(f"colour field {c!r} gave {vals.shape[0]} values for "
                                 f"{sim.n} particles")
            field = vals
        return {"step": sim.step, "time": sim.time, "n": sim.n, "positions": pos,
                "colour": c, "field": field, "walls": walls, "energies": sim.energies(),
                "cundall": self._cundall, "dec": self._dec, "classes": self._classes,
                "order": self._order,
                "box": self._box, "paused": self._paused,
                "roundtrips": self._take_roundtrips()}

    def _take_roundtrips(self) -> list:
        """The request times the frame being read is the first to show (then cleared)."""
        t, self._pending_roundtrips = self._pending_roundtrips, []
        return t

    # ---- the sender (its own thread) ----------------------------------------------------
    def _send_loop(self) -> None:
        lut = fr.colour_lut("viridis")
        while True:
            with self._cv:
                while self._mailbox is None and not self._closed:
                    self._cv.wait(0.5)
                if self._closed:
                    return
                frame, self._mailbox = self._mailbox, None
            c0 = _time.thread_time()
            try:
                self._send(frame, lut)
                self.stats["frames_sent"] += 1
                t = _time.perf_counter()
                self.stats["roundtrip_ms"].extend(1e3 * (t - t0) for t0 in frame["roundtrips"])
            except Exception as e:   # a failed frame must not stop the view or the run
                if not self._closed:
                    self.stats["errors"].append(f"frame at step {frame['step']}: {e}")
            finally:
                self.stats["sender_cpu_s"] += _time.thread_time() - c0
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def _send(self, frame: dict, lut: np.ndarray) -> None:
        clouds, frame["limits"] = fr.encode_particles(
            frame["positions"], frame["field"], frame["colour"], frame["dec"],
            frame["classes"], lut, order=frame["order"])
        verts, faces = fr.walls_mesh(frame["walls"], *frame["box"])
        scene = self.server.scene
        with self.server.atomic():
            if len(self._clouds) != len(clouds) or any(
                    len(h.points) != len(c[0]) for h, c in zip(self._clouds, clouds)):
                for h in self._clouds:
                    h.remove()
                self._clouds = [scene.add_point_cloud(
                    f"/particles/{k}", p, colors=rgb, point_size=d, point_shape="circle",
                    precision="float32", point_shading="gradient")
                    for k, (p, rgb, d) in enumerate(clouds)]
            else:
                for h, (p, rgb, d) in zip(self._clouds, clouds):
                    h.points = p
                    h.colors = rgb
            if len(faces):
                if self._walls_handle is None or self._walls_nfaces != len(faces):
                    if self._walls_handle is not None:
                        self._walls_handle.remove()
                    self._walls_handle = scene.add_mesh_simple(
                        "/walls", verts, faces, color=(150, 150, 160), opacity=0.25,
                        side="double", flat_shading=True)
                    self._walls_nfaces = len(faces)
                else:
                    self._walls_handle.vertices = verts
            self.status.content = self._status_text(frame)
            lo, hi = frame["limits"]
            label = fr.COLOUR_FIELDS.get(frame["colour"], frame["colour"])
            self.legend.content = (f"{label}: tab10 by index" if frame["colour"] == "material"
                                   else f"{label}: {lo:.4g} (purple) .. {hi:.4g} (yellow)")
            self.pause_button.label = "Resume" if frame["paused"] else "Pause"
        buf = getattr(self.server._websock_server, "_broadcast_buffer", None)
        if buf is not None:
            self._mark = buf.message_counter - 1
        self.server.flush()

    @staticmethod
    def _status_text(frame: dict) -> str:
        e = frame["energies"]
        cd = frame["cundall"]
        lines = [
            f"**{'PAUSED' if frame['paused'] else 'running'}**  ",
            f"t = {frame['time']:.6g} s, step {frame['step']}  ",
            f"Cundall number {cd:.3g} particle-steps/s  " if math.isfinite(cd) else
            "Cundall number: (measuring)  ",
            f"kinetic {e['kinetic']:.4g} J, rotational {e['rotational']:.4g} J  ",
            f"elastic {e['elastic']:.4g} J, potential {e['potential']:.4g} J  ",
            f"damping {e['damping']:.4g} J, friction {e['friction']:.4g} J  ",
            f"boundary work {e['boundary_work']:.4g} J  ",
            f"closure error {e['closure_error']:.3g} J",
        ]
        note = frame["dec"].note()
        if note:
            lines.append(f"\n\n*{note}*")
        return "\n".join(lines)

    def detach(self) -> None:
        """Stop feeding and steering the run (the page stays served); ``attach`` again."""
        if self._observer in self.sim._observers:
            self.sim.detach(self._observer)

    def attach(self) -> None:
        """Feed and steer the run again after ``detach`` (from the next step on, also
        within a run)."""
        if self._closed:
            raise ValueError("this view is closed")
        if self._observer not in self.sim._observers:
            self._observer = self.sim.attach(self._observe, every=1)
            self._observer.next_step = self.sim.step + 1
            self._last_call = None
            self._rate = None

    # ---- the end -------------------------------------------------------------------
    def close(self) -> None:
        """Detach from the run, end recording, stop the server. The run goes on (or
        ends) as without the view."""
        if self._closed:
            return
        self._closed = True
        self._paused = False
        try:
            self.sim.detach(self._observer)
        except ValueError:
            pass
        if self._recorder is not None:
            try:
                self._set_recording(self.sim, False)
            except Exception:
                pass
        with self._cv:
            self._cv.notify_all()
        self._sender.join(timeout=5)
        self.server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def wait_for_page(self, timeout: float = 30.0) -> bool:
        """Wait until a page is connected (at most ``timeout`` s); whether one is."""
        t_end = _time.monotonic() + timeout
        while _time.monotonic() < t_end:
            if self.server.get_clients():
                return True
            _time.sleep(0.05)
        return bool(self.server.get_clients())
