"""XDMF 3 files beside an HDF5 trajectory, so that ParaView (its default reader
"Xdmf3ReaderS", "Xdmf3ReaderT" and the legacy "XDMF Reader") and meshio's
``TimeSeriesReader`` open a run: a temporal collection of Polyvertex grids, one per frame.

Every DataItem names a whole HDF5 dataset (``Format="HDF"``), because neither the Xdmf3
readers nor meshio read HyperSlab items, and meshio reads the whole dataset a DataItem
names. Frame k of a ``[frame, ...]`` dataset is therefore exposed as a virtual dataset
(HDF5 VDS, no data copied) ``/xdmf/<field>/<k>`` that maps onto row k of the H5MD
``value``; the Polyvertex topology has its connectivity ``/xdmf/connectivity`` [n, 1].
Positions are also a point attribute, since meshio reads the points of the first grid
only. These views are written into the trajectory when the XDMF file is written.

When the trajectory holds polygon walls with their vertices, a second file
``<stem>_walls.xmf`` holds them as a temporal collection of triangle grids (each convex
polygon cut into a fan; meshio reads no polygon cells); cylinders and infinite planes
have no polygon to draw and are left out of it.

``validate_xdmf`` parses such a file and checks what these readers need.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Optional

import h5py
import numpy as np

from ..errors import HidemError
from .frames import FIELDS

__all__ = ["write_xdmf", "validate_xdmf", "walls_xmf_path"]

#: the group of the trajectory that holds what the XDMF files reference besides the
#: H5MD datasets: per-frame views and the topologies
VIEWS = "xdmf"


def walls_xmf_path(xmf_path) -> Path:
    """The walls' XDMF file that goes with ``xmf_path``: ``<stem>_walls.xmf``."""
    p = Path(xmf_path)
    return p.with_name(p.stem + "_walls.xmf")


def _number(dtype) -> tuple:
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return "Float", dt.itemsize
    if dt.kind == "i":
        return "Int", dt.itemsize
    if dt.kind == "u":
        return "UInt", dt.itemsize
    raise HidemError(f"XDMF cannot describe the dtype {dt}")


class _Item:
    """What a DataItem says of a dataset: its path, shape and dtype (read once)."""

    def __init__(self, name: str, shape: tuple, dtype):
        self.name, self.shape, self.dtype = name, tuple(shape), np.dtype(dtype)

    @classmethod
    def of(cls, dset) -> "_Item":
        return cls(dset.name, dset.shape, dset.dtype)


def _hdf_item(parent, ref: str, item: _Item) -> ET.Element:
    nt, prec = _number(item.dtype)
    e = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(s) for s in item.shape),
                      NumberType=nt, Precision=str(prec), Format="HDF")
    e.text = f"{ref}:{item.name}"
    return e


def _attribute(grid, name, kind, center="Node"):
    return ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center=center)


def _tostring(root) -> str:
    ET.indent(root, space=" ")
    return '<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n' + \
        ET.tostring(root, encoding="unicode") + "\n"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _frame_views(f, key: str, src, F: int) -> list:
    """Virtual datasets ``/xdmf/<key>/<k>``, k < F, each row k of ``src`` [frame, ...]
    (the source named "." is this same file); made where missing. Returns their items."""
    g = f.require_group(f"{VIEWS}/{key}")
    shape, dtype, tail = src.shape, src.dtype, src.shape[1:]
    have = set(g)
    for k in range(F):
        if str(k) not in have:
            layout = h5py.VirtualLayout(shape=tail, dtype=dtype)
            layout[...] = h5py.VirtualSource(".", src.name, shape=shape)[k]
            g.create_virtual_dataset(str(k), layout)
    return [_Item(f"/{VIEWS}/{key}/{k}", tail, dtype) for k in range(F)]


def _static(f, key: str, data) -> _Item:
    """A static dataset ``/xdmf/<key>`` holding ``data`` (rewritten when it differs)."""
    path = f"{VIEWS}/{key}"
    if path in f:
        d = f[path]
        if d.shape == data.shape and d.dtype == data.dtype and np.array_equal(d[()], data):
            return _Item.of(d)
        del f[path]
    return _Item.of(f.create_dataset(path, data=data))


def _fan_triangles(mixed) -> np.ndarray:
    """Triangles [m, 3] of the convex polygons of an XDMF Mixed list (3, k, k ids)."""
    tri = []
    i = 0
    while i < len(mixed):
        k = int(mixed[i + 1])
        ids = mixed[i + 2:i + 2 + k]
        tri += [(ids[0], ids[j], ids[j + 1]) for j in range(1, k - 1)]
        i += 2 + k
    return np.array(tri, dtype=np.int32).reshape(-1, 3)


def _needs_views(f, part) -> bool:
    """True when the file lacks a view or topology that the XDMF files reference."""
    if "position" not in part:
        return False                           # refused by _write_files
    F = int(part["position"]["step"].shape[0])
    keys = [k for k in FIELDS if k in part and "value" in part[k]]
    need = [f"{VIEWS}/{k}" for k in keys]
    static = [f"{VIEWS}/connectivity"]
    if "walls" in f and "topology" in f["walls"] and "vertices" in f["walls"]:
        need.append(f"{VIEWS}/walls/vertices")
        static.append(f"{VIEWS}/walls/triangles")
    if any(p not in f for p in need + static):
        return True
    return any(len(f[p]) < F or any(str(k) not in f[p] for k in range(F)) for p in need)


def write_xdmf(h5path, xmf_path=None, h5file: Optional[h5py.File] = None) -> Path:
    """Write the XDMF 3 file of an HDF5 trajectory (and ``<stem>_walls.xmf`` when it
    holds polygon walls), adding to the trajectory the per-frame views they reference
    (module docstring).

    Parameters
    ----------
    h5path : the trajectory (layout of hidem.io.hdf5)
    xmf_path : the XDMF file (default: the HDF5 path with suffix .xmf); the HDF5 file is
        referenced relative to it
    h5file : an open, writable h5py.File of ``h5path`` to use instead (the writer's own
        handle)

    Returns the path of the XDMF file.
    """
    h5path = Path(h5path)
    xmf_path = Path(xmf_path) if xmf_path is not None else h5path.with_suffix(".xmf")
    ref = os.path.relpath(h5path.resolve(), xmf_path.resolve().parent)
    own = h5file is None
    f = h5py.File(h5path, "r", locking=False) if own else h5file
    try:
        if "particles/all" not in f:
            raise HidemError(f"{h5path} is not a hidem trajectory (no /particles/all)")
        part = f["particles/all"]
        if own and _needs_views(f, part):
            f.close()
            f = h5py.File(h5path, "a", locking=False)
            part = f["particles/all"]
        _write_files(f, part, ref, h5path, xmf_path)
    finally:
        if own:
            f.close()
    return xmf_path


def _write_files(f, part, ref, h5path, xmf_path) -> None:
    fields = [k for k in FIELDS if k in part and "value" in part[k]]
    if "position" not in fields:
        raise HidemError(f"{h5path} holds no positions: nothing to show")
    steps = part["position"]["step"][()]
    times = part["position"]["time"][()]
    F = len(steps)
    n = int(part["radius"].shape[0])
    views = {fld: _frame_views(f, fld, part[fld]["value"], F) for fld in fields}
    conn = _static(f, "connectivity", np.arange(n, dtype=np.int32).reshape(n, 1))
    statics = [(k, _Item.of(part[k])) for k in ("radius", "mass", "id", "species",
                                                  "material")
               if k in part and isinstance(part[k], h5py.Dataset)]
    root = ET.Element("Xdmf", Version="3.0")
    dom = ET.SubElement(root, "Domain")
    coll = ET.SubElement(dom, "Grid", Name="particles", GridType="Collection",
                         CollectionType="Temporal")
    for k in range(F):
        g = ET.SubElement(coll, "Grid", Name=f"step_{int(steps[k])}", GridType="Uniform")
        ET.SubElement(g, "Time", Value=repr(float(times[k])))
        t = ET.SubElement(g, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                          NodesPerElement="1")
        _hdf_item(t, ref, conn)
        geo = ET.SubElement(g, "Geometry", GeometryType="XYZ")
        _hdf_item(geo, ref, views["position"][k])
        for name, d in statics:
            _hdf_item(_attribute(g, name, "Scalar"), ref, d)
        for fld in fields:
            _hdf_item(_attribute(g, fld, "Vector"), ref, views[fld][k])
    _write_atomic(xmf_path, _tostring(root))

    if "walls" in f and "topology" in f["walls"] and "vertices" in f["walls"]:
        wg = f["walls"]
        verts = _frame_views(f, "walls/vertices", wg["vertices"]["value"], F)
        tri = _static(f, "walls/triangles", _fan_triangles(wg["topology"][()]))
        root = ET.Element("Xdmf", Version="3.0")
        dom = ET.SubElement(root, "Domain")
        coll = ET.SubElement(dom, "Grid", Name="walls", GridType="Collection",
                             CollectionType="Temporal")
        for k in range(F):
            g = ET.SubElement(coll, "Grid", Name=f"walls_{int(steps[k])}",
                              GridType="Uniform")
            ET.SubElement(g, "Time", Value=repr(float(times[k])))
            t = ET.SubElement(g, "Topology", TopologyType="Triangle",
                              NumberOfElements=str(tri.shape[0]), NodesPerElement="3")
            _hdf_item(t, ref, tri)
            geo = ET.SubElement(g, "Geometry", GeometryType="XYZ")
            _hdf_item(geo, ref, verts[k])
            # meshio reads the points of the first grid only: the moving vertices again
            _hdf_item(_attribute(g, "position", "Vector"), ref, verts[k])
        _write_atomic(walls_xmf_path(xmf_path), _tostring(root))
    f.flush()


# ---- validation ------------------------------------------------------------------------
# What the readers need, as found with Xdmf3ReaderS, the legacy XDMF reader and meshio:
# DataItems with a Format that name whole datasets (no HyperSlab, no Function), one
# Domain, a temporal collection of Uniform grids with a Time each, a topology with its
# connectivity, an XYZ geometry, Node attributes of one value (Scalar) or three (Vector)
# per point; virtual datasets whose sources exist.

def _dims(e) -> tuple:
    d = e.get("Dimensions")
    if d is None:
        raise ValueError(f"a <{e.tag}> has no Dimensions")
    return tuple(int(x) for x in d.split())


def _open_ref(e, base: Path, files: dict):
    text = (e.text or "").strip()
    if text.count(":") != 1:
        raise ValueError(f"HDF DataItem {text!r} is not 'file:/dataset' (meshio splits "
                         f"at the one ':')")
    fname, dname = text.split(":")
    if not dname.startswith("/"):
        raise ValueError(f"HDF DataItem {text!r}: the dataset path must start with '/'")
    fpath = (base / fname).resolve()
    if fpath not in files:
        if not fpath.is_file():
            raise ValueError(f"the HDF5 file {fname} (from {base}) does not exist")
        files[fpath] = h5py.File(fpath, "r", locking=False)
    f = files[fpath]
    if dname not in f or not isinstance(f[dname], h5py.Dataset):
        raise ValueError(f"{fname}:{dname} does not exist")
    return fname, dname, f[dname], fpath


def _check_virtual(d, fname, dname, fpath: Path, files: dict) -> None:
    """A virtual dataset reads as fill values where a source is missing: check each."""
    for m in d.virtual_sources():
        src_path = fpath if m.file_name == "." else (fpath.parent / m.file_name).resolve()
        if not src_path.is_file():
            raise ValueError(f"{fname}:{dname} is a view of {m.file_name}, which does "
                             f"not exist")
        if src_path not in files:
            files[src_path] = h5py.File(src_path, "r", locking=False)
        sf = files[src_path]
        if m.dset_name not in sf:
            raise ValueError(f"{fname}:{dname} is a view of {m.dset_name}, which does "
                             f"not exist")
        shape = sf[m.dset_name].shape
        lo, hi = m.src_space.get_select_bounds()
        if len(hi) != len(shape) or any(h >= s for h, s in zip(hi, shape)):
            raise ValueError(f"{fname}:{dname} views rows {lo}..{hi} of {m.dset_name}, "
                             f"which has shape {shape}")


def _check_item(e, base: Path, files: dict, checked: list) -> np.ndarray:
    """Check a DataItem as the readers take it; returns its values' shape."""
    it = e.get("ItemType", "Uniform")
    if it != "Uniform":
        raise ValueError(f"DataItem ItemType={it!r}: ParaView's Xdmf3 readers and meshio "
                         f"read only plain (Uniform) items naming a whole dataset")
    if e.get("DataType") and e.get("NumberType"):
        raise ValueError("a DataItem has both DataType and NumberType (meshio refuses it)")
    fmt = e.get("Format")
    if fmt is None:
        raise ValueError("a DataItem has no Format (meshio needs it)")
    dims = _dims(e)
    if fmt == "XML":
        vals = (e.text or "").split()
        if len(vals) != int(np.prod(dims)):
            raise ValueError(f"XML DataItem holds {len(vals)} values, declares {dims}")
        return dims
    if fmt != "HDF":
        raise ValueError(f"DataItem Format {fmt!r} is not checked here")
    fname, dname, d, fpath = _open_ref(e, base, files)
    if dims != d.shape:
        raise ValueError(f"{fname}:{dname} has shape {d.shape}, the XDMF says {dims} "
                         f"(readers take the whole dataset)")
    nt, prec = _number(d.dtype)
    if (e.get("NumberType") or e.get("DataType") or "Float") != nt or \
            int(e.get("Precision", "4")) != prec:
        raise ValueError(f"{fname}:{dname} is {d.dtype}, the XDMF says "
                         f"{e.get('NumberType')}/{e.get('Precision')}")
    if d.is_virtual:
        _check_virtual(d, fname, dname, fpath, files)
    checked.append((dname, d.shape))
    return dims


def _read_item(e, base: Path, files: dict) -> np.ndarray:
    if e.get("Format") == "XML":
        return np.array(e.text.split(), dtype=np.int64)
    return _open_ref(e, base, files)[2][()]


#: nodes per cell of the topologies written here
_NODES = {"Polyvertex": 1, "Triangle": 3}


def validate_xdmf(xmf_path) -> list:
    """Parse an XDMF file written by ``write_xdmf`` and check what ParaView's readers
    and meshio's TimeSeriesReader need: version 3, one Domain holding a temporal
    collection of Uniform grids each with a Time, a Polyvertex or Triangle topology
    whose connectivity has NumberOfElements rows of point indices, an XYZ geometry,
    Node attributes of 1 (Scalar) or 3 (Vector) values per point; every DataItem has a
    Format and names a whole dataset (no HyperSlab) of the declared shape and number
    type; every virtual dataset's source exists and holds the rows it views. Returns
    the checked (dataset, shape) pairs; raises ValueError naming the first problem."""
    xmf_path = Path(xmf_path)
    root = ET.parse(xmf_path).getroot()
    if root.tag != "Xdmf" or (root.get("Version") or "").split(".")[0] != "3":
        raise ValueError(f"{xmf_path}: the root is not <Xdmf Version=\"3.x\">")
    if len(list(root)) != 1 or root[0].tag != "Domain":
        raise ValueError(f"{xmf_path}: the Xdmf element must hold one <Domain> only")
    dom = root[0]
    base = xmf_path.resolve().parent
    files: dict = {}
    checked: list = []
    try:
        colls = dom.findall("Grid")
        if not colls:
            raise ValueError("no <Grid> in the Domain")
        for coll in colls:
            if coll.get("GridType") != "Collection" or coll.get("CollectionType") != "Temporal":
                raise ValueError("the top grid is not a temporal collection")
            times = []
            grids = coll.findall("Grid")
            if not grids:
                raise ValueError("the temporal collection holds no grid")
            for g in grids:
                name = g.get("Name")
                if g.get("GridType") != "Uniform":
                    raise ValueError(f"grid {name} is not Uniform")
                t = g.find("Time")
                if t is None:
                    raise ValueError(f"grid {name} has no <Time>")
                times.append(float(t.get("Value")))
                topo = g.find("Topology")
                geo = g.find("Geometry")
                if topo is None or geo is None or geo.get("GeometryType") != "XYZ":
                    raise ValueError(f"grid {name} needs a Topology and an XYZ Geometry")
                geo_items = geo.findall("DataItem")
                if len(geo_items) != 1:
                    raise ValueError(f"grid {name}: the Geometry needs one DataItem")
                gd = _check_item(geo_items[0], base, files, checked)
                if len(gd) != 2 or gd[1] != 3:
                    raise ValueError(f"grid {name}: the geometry is {gd}, not (points, 3)")
                npts = gd[0]
                tt = topo.get("TopologyType")
                if tt not in _NODES:
                    raise ValueError(f"grid {name}: topology {tt!r} is not checked here")
                items = topo.findall("DataItem")
                if len(items) != 1:
                    raise ValueError(f"grid {name}: the {tt} topology needs its "
                                     f"connectivity (one DataItem; Xdmf3 reads no "
                                     f"topology without)")
                nelem = int(topo.get("NumberOfElements", "-1"))
                npe = _NODES[tt]
                if int(topo.get("NodesPerElement", npe)) != npe:
                    raise ValueError(f"grid {name}: a {tt} has {npe} nodes per element")
                cd = _check_item(items[0], base, files, checked)
                if cd != (nelem, npe):
                    raise ValueError(f"grid {name}: the connectivity is {cd}, the topology "
                                     f"says {nelem} elements of {npe} nodes")
                ids = _read_item(items[0], base, files)
                if ids.size and (ids.min() < 0 or ids.max() >= npts):
                    raise ValueError(f"grid {name}: the connectivity refers to points "
                                     f"outside 0..{npts - 1}")
                for a in g.findall("Attribute"):
                    items = a.findall("DataItem")
                    if len(items) != 1:
                        raise ValueError(f"attribute {a.get('Name')} needs one DataItem")
                    ad = _check_item(items[0], base, files, checked)
                    comp = {"Scalar": 1, "Vector": 3}.get(a.get("AttributeType"))
                    if comp is None or a.get("Center") != "Node":
                        raise ValueError(f"attribute {a.get('Name')}: only Node Scalar / "
                                         f"Vector attributes are written")
                    if int(np.prod(ad)) != comp * npts or ad[0] != npts:
                        raise ValueError(f"grid {name}: attribute {a.get('Name')} has shape "
                                         f"{ad} for {npts} points")
            if any(b < a for a, b in zip(times, times[1:])):
                raise ValueError("the times of the collection are not in order")
    finally:
        for f in files.values():
            f.close()
    return checked
