"""PNG frames of a run with matplotlib (Agg backend, imported lazily).

Spheres are projected orthographically and drawn as discs of their true radius in data
units, back to front (an EllipseCollection: 10^5 spheres take a few seconds). Walls are
drawn as outlines: polygon edges, the end circles and silhouette lines of a cylinder,
the outline of a sphere, and the trace of a plane on the scene's bounding box.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from .frames import is_simulation, simulation_frame

__all__ = ["render_frame", "view_basis", "VIEWS"]

#: named views as (elevation, azimuth) [degrees], matplotlib's 3-D convention: the
#: viewer sits in the direction (cos e cos a, cos e sin a, sin e) from the scene
VIEWS = {"front": (0.0, -90.0), "side": (0.0, 0.0), "top": (90.0, -90.0)}


#: the plot's axes in the image (left, bottom, width, height, as fractions): room on the
#: left and below for the tick labels and the axis labels; a colour bar takes 0.14 of
#: the width
AXES_BOX = (0.18, 0.11, 0.78, 0.81)


def view_basis(view) -> tuple:
    """(right, up, toward_viewer) unit vectors of a view: "front" (looking along +y,
    x to the right, z up), "side" (looking along -x, y right, z up), "top" (looking
    down -z, x right, y up), or (elevation, azimuth) in degrees."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"view = {view!r} is unknown: use one of {list(VIEWS)} or "
                             f"(elevation, azimuth) in degrees")
        elev, azim = VIEWS[view]
    else:
        try:
            elev, azim = (float(x) for x in view)
        except (TypeError, ValueError):
            raise ValueError(f"view = {view!r}: give a name {list(VIEWS)} or (elevation, "
                             f"azimuth) in degrees") from None
        if not (math.isfinite(elev) and math.isfinite(azim)):
            raise ValueError(f"view = {view!r} must be finite")
    e, a = math.radians(elev), math.radians(azim)
    d = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    right = np.array([-math.sin(a), math.cos(a), 0.0])
    up = np.cross(d, right)
    return right, up / np.linalg.norm(up), d


def _polygon_normal(v) -> Optional[np.ndarray]:
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    if len(v) < 3:
        return None
    nrm = np.cross(v[1] - v[0], v[2] - v[0])
    for k in range(3, len(v)):
        if np.linalg.norm(nrm) > 0:
            break
        nrm = np.cross(v[1] - v[0], v[k] - v[0])
    norm = np.linalg.norm(nrm)
    return nrm / norm if norm > 0 else None


def auto_view(walls) -> Union[str, tuple]:
    """The view ``view="auto"`` picks from a frame's walls: along the axis of the first
    finite cylinder, else along the normal of the two parallel polygons with the most
    vertices (at least 5: a drum's end caps), else "front". Returns a view name or
    (elevation, azimuth) [degrees]."""
    axis = None
    for w in walls or []:
        if w.get("kind") == "cylinder" and float(w.get("half_length", 0.0)) > 0 and \
                w.get("normal") is not None:
            axis = np.asarray(w["normal"], dtype=float)
            break
    if axis is None:
        caps = [(len(w["vertices"]), _polygon_normal(w["vertices"])) for w in walls or []
                if w.get("kind") == "polygon" and w.get("vertices") is not None
                and len(w["vertices"]) >= 5]
        caps = [(k, nrm) for k, nrm in caps if nrm is not None]
        for i, (k, nrm) in sorted(enumerate(caps), key=lambda c: -c[1][0]):
            if any(abs(abs(float(nrm @ m)) - 1.0) < 1e-9 for j, (_, m) in enumerate(caps)
                   if j != i):
                axis = nrm
                break
    if axis is None or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
        return "front"
    a = axis / np.linalg.norm(axis)
    if a[np.argmax(np.abs(a))] < 0:            # one of the two ends, the same every time
        a = -a
    return (math.degrees(math.asin(max(-1.0, min(1.0, float(a[2]))))),
            math.degrees(math.atan2(float(a[1]), float(a[0]))))


def _source_frame(source, frame: int) -> dict:
    if is_simulation(source):
        return simulation_frame(source, fields=("position", "velocity"), energies=False)
    if isinstance(source, (str, Path)):
        from .hdf5 import read_frame  # noqa: PLC0415
        p = Path(source)
        if p.suffix.lower() == ".bin":
            from .program import read_snapshot  # noqa: PLC0415
            return read_snapshot(p)
        return read_frame(p, frame)
    if isinstance(source, dict):
        if "position" not in source or "radius" not in source:
            raise ValueError("the frame dict needs 'position' and 'radius'")
        pos = np.asarray(source["position"])
        if pos.ndim == 3:
            from .hdf5 import trajectory_frame  # noqa: PLC0415
            return trajectory_frame(source, frame)
        return source
    raise ValueError(f"render_frame needs a Simulation, a frame dict, a trajectory dict or "
                     f"a file, got {type(source).__name__}")


def _colors(fr: dict, color_by, n: int):
    """(rgba (n, 4), label, norm, cmap) for the discs."""
    import matplotlib  # noqa: PLC0415
    from matplotlib import colors as mcolors  # noqa: PLC0415
    if isinstance(color_by, str):
        if color_by == "material":
            mat = np.asarray(fr.get("material", np.zeros(n, dtype=int)))
            cmap = matplotlib.colormaps["tab10"]
            return cmap(np.mod(mat, 10)), None, None, None
        if color_by == "speed":
            if fr.get("velocity") is None:
                raise ValueError("color_by='speed' needs velocities in the source")
            values = np.linalg.norm(np.asarray(fr["velocity"]), axis=1)
            label = "speed [m/s]"
        elif color_by == "id":
            values = np.asarray(fr["id"], dtype=float)
            label = "id"
        else:
            raise ValueError(f"color_by = {color_by!r}: use 'material', 'speed', 'id' or an "
                             f"array of {n} values")
    else:
        values = np.asarray(color_by, dtype=float)
        if values.shape != (n,):
            raise ValueError(f"color_by array must have shape ({n},), got {values.shape}")
        label = None
    cmap = matplotlib.colormaps["viridis"]
    fin = values[np.isfinite(values)]
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1.0
    norm = mcolors.Normalize(lo, hi)
    return cmap(norm(values)), label, norm, cmap


def _scene_box(fr: dict, walls: list) -> tuple:
    pos = np.asarray(fr["position"], dtype=float).reshape(-1, 3)
    r = np.asarray(fr["radius"], dtype=float)
    pts = [pos - r[:, None], pos + r[:, None]] if len(pos) else []
    for w in walls:
        kind = w.get("kind")
        if kind == "polygon" and w.get("vertices") is not None and len(w["vertices"]):
            pts.append(np.asarray(w["vertices"], dtype=float))
        elif kind == "cylinder" and w.get("point") is not None:
            h = float(w.get("half_length", 0.0))
            if h > 0:
                rad = float(w["radius"])
                for s in (-h, h):
                    c = np.asarray(w["point"]) + s * np.asarray(w["normal"])
                    pts.append(np.array([c - rad, c + rad]))
        elif kind == "sphere" and w.get("point") is not None:
            rad = float(w["radius"])
            c = np.asarray(w["point"], dtype=float)
            pts.append(np.array([c - rad, c + rad]))
        elif kind == "plane" and w.get("point") is not None:
            pts.append(np.asarray(w["point"], dtype=float)[None, :])
    if not pts:
        return np.zeros(3) - 1.0, np.zeros(3) + 1.0
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.02 * max(float(np.max(hi - lo)), 1e-12)
    return lo - pad, hi + pad


def _plane_box_polygon(p, nrm, lo, hi) -> np.ndarray:
    """The polygon where the plane (p, n) cuts the box [lo, hi] (vertices in order)."""
    corners = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1],
                         lo[2] if i & 4 == 0 else hi[2]] for i in range(8)])
    d = (corners - p) @ nrm
    pts = []
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") != 1:
                continue
            da, db = d[a], d[b]
            if da == 0:
                pts.append(corners[a])
            if (da < 0 < db) or (db < 0 < da):
                t = da / (da - db)
                pts.append(corners[a] + t * (corners[b] - corners[a]))
    if len(pts) < 2:
        return np.zeros((0, 3))
    pts = np.unique(np.round(np.array(pts), 15), axis=0)
    c = pts.mean(axis=0)
    t = np.array([1.0, 0, 0]) if abs(nrm[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(nrm, t)
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    ang = np.arctan2((pts - c) @ v, (pts - c) @ u)
    return pts[np.argsort(ang)]


def _wall_lines(w: dict, lo, hi, right, up, toward) -> list:
    """Projected polylines (each (m, 2)) outlining a wall; closed ones repeat the start."""
    kind = w.get("kind")
    P = np.stack([right, up])

    def proj(x):
        return np.asarray(x, dtype=float) @ P.T

    if kind == "polygon":
        v = w.get("vertices")
        if v is None or len(v) < 2:
            return []
        v = np.asarray(v, dtype=float)
        return [proj(np.vstack([v, v[:1]]))]
    if w.get("point") is None or w.get("normal") is None:
        return []
    p = np.asarray(w["point"], dtype=float)
    a = np.asarray(w["normal"], dtype=float)
    a = a / np.linalg.norm(a)
    if kind == "plane":
        if abs(abs(float(a @ toward)) - 1.0) < 1e-9:
            return []          # seen face on, its outline is the scene box: a second frame
        poly = _plane_box_polygon(p, a, lo, hi)
        if len(poly) < 2:
            return []
        return [proj(np.vstack([poly, poly[:1]]))]
    if kind == "sphere":   # its outline: a circle about the projected centre
        q = np.linspace(0, 2 * math.pi, 129)
        c = proj(p)
        rad = float(w["radius"])
        return [np.column_stack([c[0] + rad * np.cos(q), c[1] + rad * np.sin(q)])]
    if kind == "cylinder":
        rad = float(w["radius"])
        h = float(w.get("half_length", 0.0))
        if h > 0:
            s0, s1 = -h, h
        else:  # infinite: the stretch of the axis inside the scene box
            corners = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1],
                                 lo[2] if i & 4 == 0 else hi[2]] for i in range(8)])
            s = (corners - p) @ a
            s0, s1 = float(s.min()), float(s.max())
        t = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(a, t)
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        q = np.linspace(0, 2 * math.pi, 97)
        ring = np.cos(q)[:, None] * u + np.sin(q)[:, None] * v
        lines = [proj(p + s * a + rad * ring) for s in (s0, s1)]
        # silhouette generators: the radial directions perpendicular to the view
        side = np.cross(a, toward)
        if np.linalg.norm(side) > 1e-9:
            side /= np.linalg.norm(side)
            for sg in (-1.0, 1.0):
                e = p + sg * rad * side
                lines.append(proj(np.array([e + s0 * a, e + s1 * a])))
        return lines
    return []


def _axis_label(direction) -> str:
    """ "x [m]" for a direction along an axis (sign shown), else the direction's
    components, e.g. "(0.71, 0.71, 0) [m]"."""
    d = np.asarray(direction, dtype=float)
    k = int(np.argmax(np.abs(d)))
    if abs(abs(d[k]) - 1.0) < 1e-9:
        return ("-" if d[k] < 0 else "") + "xyz"[k] + " [m]"
    return "(" + ", ".join(f"{c:.2g}" for c in d + 0.0) + ") [m]"


def render_frame(source, path, view: Union[str, Sequence[float]] = "auto",
                 color_by: Union[str, np.ndarray] = "material", walls: bool = True,
                 size: Sequence[int] = (800, 800), title: Optional[str] = None,
                 frame: int = -1, dpi: int = 100) -> Path:
    """Render one frame to a PNG.

    Parameters
    ----------
    source : a hidem.Simulation (its present state), a frame dict (``sim.snapshot()``,
        ``read_snapshot``, ``read_frame``, ``trajectory_frame``), a dict from
        ``read_trajectory`` (frame ``frame`` of it), or a file: an HDF5 trajectory
        (frame ``frame``) or a program snapshot (.bin)
    path : the PNG file to write
    view : "auto" (along a cylinder's or a drum's axis when the frame has one, else
        "front"; ``auto_view``), "front" (along +y), "side" (along -x), "top" (down -z),
        or (elevation, azimuth) [degrees]
    color_by : "material", "speed" (|v| [m/s], with a colour bar), "id", or an array of
        n values
    walls : draw the walls' outlines (when the source has their geometry)
    size : (width, height) of the image [pixels]
    title : text above the plot (default: step and time)
    frame : which frame of a trajectory (negative counts from the end)
    dpi : pixels per inch of the figure (the image has ``size`` pixels either way)

    Returns the path of the PNG.
    """
    try:
        w_px, h_px = (int(x) for x in size)
    except (TypeError, ValueError):
        raise ValueError(f"size = {size!r} must be (width, height) in pixels") from None
    if not (16 <= w_px <= 20000 and 16 <= h_px <= 20000):
        raise ValueError(f"size = {size!r}: width and height must be in 16..20000 pixels")
    if not (isinstance(view, str) and view == "auto"):
        view_basis(view)                       # refused before anything is read
    fr = _source_frame(source, frame)
    if isinstance(view, str) and view == "auto":
        view = auto_view(fr.get("walls"))
    right, up, toward = view_basis(view)
    pos = np.asarray(fr["position"], dtype=float).reshape(-1, 3)
    rad = np.asarray(fr["radius"], dtype=float).reshape(-1)
    n = len(pos)
    if rad.shape != (n,):
        raise ValueError(f"the frame has {n} positions but {rad.size} radii")
    rgba, label, norm, cmap = _colors(fr, color_by, n)
    wall_list = list(fr.get("walls") or []) if walls else []

    # the Agg canvas directly: no pyplot, no global backend switch
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.collections import EllipseCollection, LineCollection  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(w_px / dpi, h_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    has_bar = label is not None or (norm is not None and not isinstance(color_by, str))
    ax_box = list(AXES_BOX)
    if has_bar:
        ax_box[2] -= 0.14
    ax = fig.add_axes(ax_box)
    ax.set_facecolor("white")
    xy = pos @ np.stack([right, up]).T
    depth = pos @ toward
    order = np.argsort(depth, kind="stable")  # far first: the near ones cover them
    lo, hi = _scene_box(fr, wall_list)
    if n:
        coll = EllipseCollection(2 * rad[order], 2 * rad[order], np.zeros(n), units="xy",
                                 offsets=xy[order], offset_transform=ax.transData,
                                 facecolors=rgba[order],
                                 edgecolors=(0, 0, 0, 0.6),
                                 linewidths=0.3 if n < 20000 else 0.0)
        ax.add_collection(coll)
    segs = []
    for w in wall_list:
        segs += _wall_lines(w, lo, hi, right, up, toward)
    if segs:
        ax.add_collection(LineCollection(segs, colors="0.25", linewidths=1.0))
    # limits: the scene box seen from the view
    corners = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1],
                         lo[2] if i & 4 == 0 else hi[2]] for i in range(8)])
    cxy = corners @ np.stack([right, up]).T
    if n:
        ext = np.concatenate([xy - rad[:, None], xy + rad[:, None], cxy])
    else:
        ext = cxy
    xmin, ymin = ext.min(axis=0)
    xmax, ymax = ext.max(axis=0)
    # widen one range so that a metre is as long across as up (the axes' pixel shape)
    bw, bh = ax_box[2] * w_px, ax_box[3] * h_px
    dx, dy = max(xmax - xmin, 1e-12), max(ymax - ymin, 1e-12)
    if dx / dy < bw / bh:
        extra = 0.5 * (dy * bw / bh - dx)
        xmin, xmax = xmin - extra, xmax + extra
    else:
        extra = 0.5 * (dx * bh / bw - dy)
        ymin, ymax = ymin - extra, ymax + extra
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(_axis_label(right))
    ax.set_ylabel(_axis_label(up))
    if title is None:
        title = f"step {fr.get('step', '?')}, t = {float(fr.get('time', float('nan'))):.6g} s"
    if title:
        ax.set_title(title, fontsize=10)
    if has_bar:
        from matplotlib.cm import ScalarMappable  # noqa: PLC0415
        cax = fig.add_axes([0.85, 0.11, 0.03, 0.81])
        sm = ScalarMappable(norm=norm, cmap=cmap)
        cb = fig.colorbar(sm, cax=cax)
        if label:
            cb.set_label(label)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path
