"""The contact network of a run as line cells, frame by frame, in one HDF5 file with an
XDMF 3 file beside it (ParaView: open ``<stem>.xmf``, colour by ``normal_force``, the
force chains show directly; the particles are in the run's own trajectory file).

Layout: ``/frames/<k:06d>/`` per frame, attributes ``step`` and ``time`` [s], datasets
``points`` (2 m, 3) [m] (the two centres of each of the m touching pairs, the second
one the nearest periodic image of the partner, so a pair across a periodic face is a
short line and not one across the box), ``lines`` (m, 2) (indices into ``points``),
cell data ``normal_force`` (m,) [N] (compression > 0), ``force`` (m, 3) [N] (on the
first particle), ``particle_i`` and ``particle_j`` (m,) (the pair's particle indices).
A group per frame for the reason given in hidem/io/varying.py: the number of contacts
changes from frame to frame, and each DataItem names a whole dataset (no HyperSlab), as
the Xdmf3 readers need.
Contacts with walls are left out (no second centre to draw a line to).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .varying import write_frames_xdmf, xdmf_attribute

__all__ = ["pair_network", "NetworkWriter", "write_network_xdmf"]


def _box_lengths(sim) -> np.ndarray:
    """Box lengths [m] on the periodic axes, 0 on the others."""
    box = sim.box
    if box is None:
        return np.zeros(3)
    axes = np.array(sim.periodic)
    return np.where(axes, box[1] - box[0], 0.0)


def pair_network(sim) -> dict:
    """The touching particle pairs now: i, j (m,) indices, branch (m, 3) [m] the vector
    from i's centre to j's (nearest periodic image), force (m, 3) [N] on i, and
    normal_force (m,) [N] = -force . branch / |branch| (compression > 0)."""
    c = sim.contacts()
    keep = c["j"] >= 0
    i, j = c["i"][keep].astype(np.int64), c["j"][keep].astype(np.int64)
    f = c["force"][keep]
    x = sim.positions
    d = x[j] - x[i]
    length = _box_lengths(sim)
    per = length > 0
    if np.any(per):
        d[:, per] -= np.round(d[:, per] / length[per]) * length[per]
    dist = np.sqrt((d * d).sum(axis=1))
    fn = -(f * d).sum(axis=1) / np.where(dist > 0, dist, 1.0)
    return {"i": i, "j": j, "branch": d, "force": f, "normal_force": fn}


class NetworkWriter:
    """Append the contact network of a Simulation, frame by frame, to ``path`` (created
    anew); ``write_xdmf`` (or ``close``) writes the XDMF file beside it."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.path, "w") as f:
            f.attrs["hidem_contact_network"] = 1
            f.create_group("frames")
        self.count = 0

    def write(self, sim, net: dict | None = None) -> dict:
        """Write sim's contact network now (or ``net``, from ``pair_network``) as the next
        frame; returns the network written."""
        net = pair_network(sim) if net is None else net
        x = sim.positions
        m = len(net["i"])
        pts = np.empty((2 * m, 3))
        pts[0::2] = x[net["i"]]
        pts[1::2] = x[net["i"]] + net["branch"]
        with h5py.File(self.path, "a") as f:
            g = f["frames"].create_group(f"{self.count:06d}")
            g.attrs["step"] = sim.step
            g.attrs["time"] = sim.time
            g.create_dataset("points", data=pts)
            g.create_dataset("lines", data=np.arange(2 * m, dtype=np.int64).reshape(m, 2))
            g.create_dataset("normal_force", data=net["normal_force"])
            g.create_dataset("force", data=net["force"])
            g.create_dataset("particle_i", data=net["i"])
            g.create_dataset("particle_j", data=net["j"])
        self.count += 1
        return net

    def write_xdmf(self) -> Path:
        """Write the XDMF file (``<stem>.xmf`` beside the HDF5 file); returns its path."""
        return write_network_xdmf(self.path)

    close = write_xdmf


def write_network_xdmf(h5path, xmfpath=None) -> Path:
    """The XDMF 3 file of the contact network frames in ``h5path``: a temporal
    collection of Polyline grids (2 nodes per element) with cell attributes."""
    def frame(g, base):
        m = int(g["lines"].shape[0])
        lines = [f'<Topology TopologyType="Polyline" NumberOfElements="{m}" '
                 f'NodesPerElement="2"><DataItem Dimensions="{m} 2" NumberType="Int" '
                 f'Precision="8" Format="HDF">{base}/lines</DataItem></Topology>',
                 f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{2 * m} 3" '
                 f'NumberType="Float" Precision="8" Format="HDF">{base}/points'
                 f'</DataItem></Geometry>']
        for name in ("normal_force", "force", "particle_i", "particle_j"):
            lines.append(xdmf_attribute(name, g[name], base, "Cell", name == "force"))
        return lines
    return write_frames_xdmf(h5path, xmfpath, "contacts", frame)


def render_network(sim, path, net: dict | None = None, title: str = "",
                   plane=(0, 1), fmax: float | None = None, dpi: int = 110) -> Path:
    """A PNG of the force chains now (matplotlib): the spheres as faint discs (the
    prescribed ones grey), every touching pair as a line between its centres, its width
    and colour by the normal force (compression; tension-free contacts are thin and pale)
    [N], projected on the ``plane`` (two axes, default x-y): the strong network (forces
    above the mean) coloured, wider for larger forces, the weak one thin and grey.
    ``fmax`` [N] fixes the top of the colour scale (default: 4 times the mean force
    now); ``dpi`` the resolution. Returns the path."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    net = pair_network(sim) if net is None else net
    a, b = plane
    x, r, fixed = sim.positions, sim.radii, sim.fixed
    lo = (x - r[:, None]).min(axis=0)
    hi = (x + r[:, None]).max(axis=0)
    span = hi - lo
    fig = Figure(figsize=(8.0, max(2.5, 8.0 * span[b] / span[a]) + 0.8), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0.02, 0.02, 0.86, 0.9])
    cax = fig.add_axes([0.9, 0.1, 0.025, 0.75])
    grey = np.where(fixed[:, None], [[0.55, 0.55, 0.55, 0.8]], [[0.85, 0.83, 0.78, 0.12]])
    ax.add_collection(EllipseCollection(2 * r, 2 * r, 0.0, units="xy",
                                        offsets=x[:, [a, b]], offset_transform=ax.transData,
                                        facecolors=grey, edgecolors="none"))
    fn = np.maximum(net["normal_force"], 0.0)
    mean = float(fn.mean()) if len(fn) else 0.0
    top = 4.0 * mean if fmax is None else float(fmax)
    top = top if top > 0 else 1.0
    seg = np.stack([x[net["i"]][:, [a, b]], (x[net["i"]] + net["branch"])[:, [a, b]]], 1)
    weak = fn < mean
    ax.add_collection(LineCollection(seg[weak], linewidths=0.4, colors=[(0.6, 0.6, 0.6, 0.6)]))
    strong = np.nonzero(~weak)[0]
    strong = strong[np.argsort(fn[strong])]      # the strongest drawn last, on top
    norm = Normalize(0.0, top)
    cmap = colormaps["inferno_r"]
    q = np.minimum(fn[strong] / top, 1.0)
    ax.add_collection(LineCollection(seg[strong], linewidths=0.5 + 3.0 * q,
                                     colors=cmap(norm(fn[strong])), capstyle="round"))
    ax.set_xlim(lo[a], hi[a])
    ax.set_ylim(lo[b], hi[b])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    from matplotlib.cm import ScalarMappable
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="normal force [N]")
    ax.set_title(title or f"t = {sim.time:.4g} s, {len(fn)} contacts", fontsize=10)
    fig.savefig(path)
    return Path(path)
