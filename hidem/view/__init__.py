"""Watch and steer a run in the browser: ``hidem.view.serve(sim)`` (docs/view.md).

    import hidem, hidem.view
    sim = hidem.scenes.lottery_drum(n_balls=3000)
    view = hidem.view.serve(sim, every=100)     # prints the address to open
    sim.run(duration=60.0)                      # the page shows it and steers it
    view.close()

The page is served by this Python process (viser: its web client, point clouds, GUI
controls with Python callbacks) on 127.0.0.1 unless another host is asked for; it never
opens a public share URL or tunnel. Between chunks an observer pushes the particles and
walls to the page and applies the page's requests (pause, step, stop, gravity, wall
motion, dt, checkpoint, record, and a scene's own controls). It is an optional extra
(``pip install hidem[view]``): this module imports no web library until ``serve`` is
called, so ``import hidem`` and a run without the view pay nothing for it.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

__all__ = ["serve", "scene_controls", "register_scene_controls", "drum_controls",
           "register_cli", "available"]

#: scene name (``sim.scene_info["name"]``) -> fn(view) adding the scene's own controls
scene_controls: dict = {}


def register_scene_controls(name: str, fn: Callable) -> None:
    """Add controls for the scenes named ``name``: ``fn(view)`` is called when a view
    of such a simulation is built (use ``view.server.gui`` and ``view.at_next_chunk``)."""
    if not (isinstance(name, str) and name and callable(fn)):
        raise ValueError(f"register_scene_controls({name!r}, {fn!r}): give a scene name "
                         f"and a function fn(view)")
    scene_controls[name] = fn


def available() -> Optional[str]:
    """None when the view can be served, else why not (the extra is not installed)."""
    import importlib.util  # noqa: PLC0415
    if importlib.util.find_spec("viser") is None:
        return ("the live view needs viser: pip install 'hidem[view]' (or pip install "
                "viser)")
    return None


def serve(sim, every: int = 100, port: int = 8080, host: str = "127.0.0.1",
          max_points: int = 1_000_000, fields: Optional[dict] = None, out="hidem_view",
          max_fps: float = 20.0, colour: str = "speed", verbose: bool = True):
    """Serve a live view of ``sim`` at http://host:port and attach it to the run.

    Parameters
    ----------
    sim : hidem.Simulation
    every : int >= 1 [steps]
        A frame every ``every`` steps at most (and at most ``max_fps`` frames per wall
        second); the page's requests are taken sooner: the observer is called at least
        every ~50 ms of wall time.
    port : int, 1..65535
        The port (viser takes the next free one when it is in use; ``view.url`` says).
    host : str
        "127.0.0.1" (default): this machine only, reach it from elsewhere with an SSH
        tunnel. Any other host is served when asked, with a warning.
    max_points : int >= 1
        Above this many particles a fixed random sample of ``max_points`` is shown, and
        the page says so.
    fields : dict name -> fn(sim) returning n values, optional
        A scene's own colour fields (e.g. broken bonds per particle), beside speed
        [m/s], material, id and |force| [N].
    out : folder
        Where "checkpoint now" and "record frames" write (made when first used).
    max_fps : float > 0 [1/s]
    colour : str
        The colour field at the start.
    verbose : bool
        Print the address.

    Returns
    -------
    hidem.view.live.LiveView (``url``, ``stats``, ``request``, ``close``).

    Raises
    ------
    ValueError
        For a bad argument (nothing is started), HidemError when the extra is missing.
    """
    why = available()
    if why is not None:
        from ..errors import HidemError  # noqa: PLC0415
        raise HidemError(why)
    from .live import LiveView  # noqa: PLC0415
    return LiveView(sim, every=every, port=port, host=host, max_points=max_points,
                    fields=fields, out=out, max_fps=max_fps, colour=colour, verbose=verbose)


# ---- the lottery drum's controls ---------------------------------------------------------

def drum_controls(view, controller=None) -> None:
    """The lottery drum's own controls: its spin [rad/s] (applied at the next chunk) and
    "Stop the drum"; ``view.drum_spin_to(omega)`` does what they do. A ``DrumController`` given (or found attached) is detached by the
    first of them, so that the hand on the page wins over the schedule."""
    from .. import scenes  # noqa: PLC0415
    sim = view.sim
    g = view.server.gui
    info = sim.scene_info
    w0 = info["drum_walls"][0]
    axis = info.get("axis", (1.0, 0.0, 0.0))
    omega0 = float(sum(a * b for a, b in zip(sim.wall_state(w0)["angular_velocity"], axis)))
    state = {"controller": controller}
    # look along the drum's axis (a little from above and aside): the hexagon and the
    # balls tumbling in it
    a = np.asarray(axis, dtype=float)
    view.camera_direction = a / np.linalg.norm(a) + np.array([0.0, -0.3, 0.25])

    def take_over(s):
        ctrl = state["controller"]
        if ctrl is None:
            ctrl = next((o.fn for o in s._observers
                         if isinstance(o.fn, scenes.DrumController)), None)
        if ctrl is not None and getattr(ctrl, "_obs", None) is not None:
            from .live import detach_now  # noqa: PLC0415
            detach_now(s, ctrl._obs)
        state["controller"] = None

    def spin(omega):
        def apply(s):
            take_over(s)
            scenes.set_drum_spin(s, omega)
        return apply

    with g.add_folder("Lottery drum"):
        view.drum_spin = g.add_number("drum spin [rad/s]", round(omega0, 6), min=-50.0,
                                      max=50.0, step=0.1)
        stop = g.add_button("Stop the drum")
    def spin_to(omega: float) -> None:
        """Spin the drum at ``omega`` [rad/s] from the next chunk on (any thread)."""
        if isinstance(omega, (int, float)) and math.isfinite(omega):
            view.at_next_chunk(spin(float(omega)))
        else:
            raise ValueError(f"drum spin = {omega!r}: give a finite number [rad/s]")

    view.drum_spin_to = spin_to
    view.drum_spin.on_update(lambda e: spin_to(float(view.drum_spin.value)))
    stop.on_click(lambda e: spin_to(0.0))


register_scene_controls("lottery_drum", drum_controls)


# ---- the command line: ``hidem view`` -------------------------------------------------------

def _cli_args(p) -> None:
    p.add_argument("scene", help="lottery_drum, dense_box, or a checkpoint file to continue")
    p.add_argument("--n", type=int, default=None,
                   help="particles of the scene (lottery drum 3000, dense box 10000)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds to run (default: until stopped from the page)")
    p.add_argument("--every", type=int, default=100, help="steps between frames")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--max-points", type=int, default=1_000_000)
    p.add_argument("--out", default="hidem_view", help="folder of checkpoints and records")


def _cli_run(args) -> int:
    from pathlib import Path  # noqa: PLC0415
    from .. import scenes  # noqa: PLC0415
    from ..simulation import Simulation  # noqa: PLC0415
    if args.scene == "lottery_drum":
        sim = scenes.lottery_drum(n_balls=args.n or 3000, omega=3.0)
        sim.skin = sim.scene_info["ball_radius"]
    elif args.scene == "dense_box":
        sim = scenes.dense_box(args.n or 10000)
    elif Path(args.scene).is_file():
        sim = Simulation.restart(args.scene)
    else:
        raise ValueError(f"scene {args.scene!r}: give lottery_drum, dense_box or an "
                         f"existing checkpoint file")
    view = serve(sim, every=args.every, port=args.port, host=args.host,
                 max_points=args.max_points, out=args.out)
    try:
        if args.duration is None:
            sim.run(steps=2**40, progress=False)      # until "Stop the run" on the page
        else:
            sim.run(duration=args.duration, progress=False)
        print(f"hidem view: run ended at t = {sim.time:.6g} s, step {sim.step}")
    finally:
        view.close()
        sim.close()
    return 0


def register_cli(register) -> None:
    """``hidem view SCENE``: run a scene (or continue a checkpoint) with the live view."""
    register("view", _cli_args, _cli_run,
             "run a scene or a checkpoint with the live view in the browser")
