"""Frames of a varying particle count (sinks and sources, issue 20) in one HDF5 file,
with an XDMF 3 file beside it that ParaView opens as a temporal collection.

Layout: ``/frames/<k:06d>/`` per frame, with attributes ``step`` and ``time`` [s] and
datasets ``position`` (n_k, 3) [m], ``velocity`` (n_k, 3) [m/s], ``radius`` (n_k,) [m],
``id`` (n_k,), ``connectivity`` (n_k, 1) and any extra per-particle fields given, each
of that frame's own length. Why not the H5MD trajectory (hidem/io/hdf5.py): H5MD 1.1
time series are ``[frame, n, ...]`` datasets of one n, and a varying count would need
padding with a fill value and a mask that neither ParaView's XDMF readers nor most h5py
scripts expect; a group per frame holds exactly the particles of that frame, h5py reads
it with plain indexing, and the XDMF file names each frame's datasets whole (no
HyperSlab items, which the Xdmf3 readers and meshio do not read).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import h5py
import numpy as np

__all__ = ["FrameWriter", "write_xdmf", "write_frames_xdmf", "xdmf_attribute"]


class FrameWriter:
    """Append frames of a Simulation to ``path`` (created anew), with extra fields
    (name -> callable(sim) returning (n,) values) written beside the standard ones."""

    def __init__(self, path, extra: Optional[dict] = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.extra = dict(extra or {})
        with h5py.File(self.path, "w") as f:
            f.attrs["hidem_varying_frames"] = 1
            f.create_group("frames")
        self.count = 0

    def write(self, sim) -> None:
        """Write sim's present state as the next frame."""
        with h5py.File(self.path, "a") as f:
            g = f["frames"].create_group(f"{self.count:06d}")
            g.attrs["step"] = sim.step
            g.attrs["time"] = sim.time
            n = sim.n
            g.create_dataset("position", data=sim.positions)
            g.create_dataset("velocity", data=sim.velocities)
            g.create_dataset("radius", data=sim.radii)
            g.create_dataset("id", data=sim.ids)
            g.create_dataset("connectivity", data=np.arange(n, dtype=np.int64)[:, None])
            for name, fn in self.extra.items():
                g.create_dataset(name, data=np.asarray(fn(sim)))
        self.count += 1

    def attach(self, sim, every: int):
        """Write a frame now and every ``every`` steps of later runs (an observer)."""
        self.write(sim)
        return sim.attach(self.write, every=every)


def xdmf_attribute(name: str, ds, base: str, center: str, vector: bool) -> str:
    """One XDMF Attribute naming the HDF5 dataset ``ds`` (at ``base``/``name``) whole."""
    dims = " ".join(str(x) for x in ds.shape)
    nt = "Float" if ds.dtype.kind == "f" else "Int"
    kind = "Vector" if vector else "Scalar"
    return (f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">'
            f'<DataItem Dimensions="{dims}" NumberType="{nt}" '
            f'Precision="{ds.dtype.itemsize}" Format="HDF">{base}/{name}'
            f'</DataItem></Attribute>')


def write_frames_xdmf(h5path, xmfpath, collection: str, frame) -> Path:
    """The XDMF 3 temporal collection ``collection`` of the groups /frames/<key> of
    ``h5path`` (each its own length): ``frame(g, base)`` gives a frame's topology,
    geometry and attribute lines (``base`` the group's path as XDMF names it). Written
    to ``xmfpath`` (default: beside the HDF5 file, .xmf); returns its path."""
    h5path = Path(h5path)
    xmfpath = h5path.with_suffix(".xmf") if xmfpath is None else Path(xmfpath)
    ref = h5path.name if xmfpath.parent.resolve() == h5path.parent.resolve() \
        else str(h5path.resolve())
    out = ['<?xml version="1.0" ?>', '<Xdmf Version="3.0">', "<Domain>",
           f'<Grid Name="{collection}" GridType="Collection" CollectionType="Temporal">']
    with h5py.File(h5path, "r") as f:
        for key in sorted(f["frames"]):
            g = f["frames"][key]
            out.append(f'<Grid Name="frame{key}" GridType="Uniform">')
            out.append(f'<Time Value="{float(g.attrs["time"])!r}"/>')
            out += frame(g, f"{ref}:/frames/{key}")
            out.append("</Grid>")
    out += ["</Grid>", "</Domain>", "</Xdmf>"]
    xmfpath.write_text("\n".join(out) + "\n")
    return xmfpath


def write_xdmf(h5path, xmfpath=None) -> Path:
    """The XDMF 3 file of the frames in ``h5path`` (default: beside it, .xmf)."""
    def frame(g, base):
        n = int(g["radius"].shape[0])
        lines = [f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" '
                 f'NodesPerElement="1"><DataItem Dimensions="{n} 1" NumberType="Int" '
                 f'Precision="8" Format="HDF">{base}/connectivity</DataItem></Topology>',
                 f'<Geometry GeometryType="XYZ"><DataItem Dimensions="{n} 3" '
                 f'NumberType="Float" Precision="8" Format="HDF">{base}/position'
                 f'</DataItem></Geometry>']
        for name in g:
            if name in ("position", "connectivity"):
                continue
            ds = g[name]
            lines.append(xdmf_attribute(name, ds, base, "Node",
                                        ds.ndim == 2 and ds.shape[1] == 3))
        return lines
    return write_frames_xdmf(h5path, xmfpath, "frames", frame)
