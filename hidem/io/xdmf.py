"""XDMF 3 files beside an HDF5 trajectory, so that ParaView (reader "Xdmf3ReaderS" /
"Xdmf3ReaderT") opens a run: a temporal collection of Polyvertex grids, one per frame,
whose points are HyperSlabs of /particles/all/position/value [frame, n, 3] and whose
point attributes are radius, id, material and every other stored field.

When the trajectory holds polygon walls with their vertices, a second file
``<stem>_walls.xmf`` holds them as a temporal collection of polygon grids (cylinders
and infinite planes have no polygon to draw and are left out of it).

``validate_xdmf`` parses such a file and checks every dataset it references.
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

_VECTOR_NAMES = {"position": "position", "velocity": "velocity",
                 "angular_velocity": "angular_velocity", "force": "force", "torque": "torque"}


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


def _hdf_item(parent, ref: str, dset) -> ET.Element:
    nt, prec = _number(dset.dtype)
    e = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(s) for s in dset.shape),
                      NumberType=nt, Precision=str(prec), Format="HDF")
    e.text = f"{ref}:{dset.name}"
    return e


def _slab(parent, ref: str, dset, k: int) -> ET.Element:
    """A HyperSlab DataItem of frame k of a [frame, ...] dataset."""
    tail = dset.shape[1:]
    rank = len(dset.shape)
    start = [k] + [0] * (rank - 1)
    stride = [1] * rank
    count = [1] + list(tail)
    # the slab's dimensions are its count (1, n, 3), as the XDMF examples write them
    e = ET.SubElement(parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab",
                      Dimensions=" ".join(str(c) for c in count))
    sel = ET.SubElement(e, "DataItem", Dimensions=f"3 {rank}", NumberType="Int",
                        Format="XML")
    sel.text = " ".join(str(x) for x in start + stride + count)
    _hdf_item(e, ref, dset)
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


def write_xdmf(h5path, xmf_path=None, h5file: Optional[h5py.File] = None) -> Path:
    """Write the XDMF 3 file of an HDF5 trajectory (and ``<stem>_walls.xmf`` when it
    holds polygon walls).

    Parameters
    ----------
    h5path : the trajectory (layout of hidem.io.hdf5)
    xmf_path : the XDMF file (default: the HDF5 path with suffix .xmf); the HDF5 file is
        referenced relative to it
    h5file : an open h5py.File of ``h5path`` to read instead (the writer's own handle)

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
        fields = [k for k in FIELDS if k in part and "value" in part[k]]
        if "position" not in fields:
            raise HidemError(f"{h5path} holds no positions: nothing to show")
        steps = part["position"]["step"][()]
        times = part["position"]["time"][()]
        F = len(steps)
        n = int(part["radius"].shape[0])
        pos = part["position"]["value"]
        root = ET.Element("Xdmf", Version="3.0")
        root.set("xmlns:xi", "http://www.w3.org/2001/XInclude")
        dom = ET.SubElement(root, "Domain")
        coll = ET.SubElement(dom, "Grid", Name="particles", GridType="Collection",
                             CollectionType="Temporal")
        for k in range(F):
            g = ET.SubElement(coll, "Grid", Name=f"step_{int(steps[k])}", GridType="Uniform")
            ET.SubElement(g, "Time", Value=repr(float(times[k])))
            ET.SubElement(g, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                          NodesPerElement="1")
            geo = ET.SubElement(g, "Geometry", GeometryType="XYZ")
            _slab(geo, ref, pos, k)
            for stat in ("radius", "id", "material"):
                if stat in part:
                    a = _attribute(g, stat, "Scalar")
                    _hdf_item(a, ref, part[stat])
            for fld in fields:
                if fld == "position":
                    continue
                a = _attribute(g, _VECTOR_NAMES[fld], "Vector")
                _slab(a, ref, part[fld]["value"], k)
        _write_atomic(xmf_path, _tostring(root))

        wpath = walls_xmf_path(xmf_path)
        if "walls" in f and "topology" in f["walls"] and "vertices" in f["walls"]:
            wg = f["walls"]
            verts = wg["vertices"]["value"]
            topo = wg["topology"]
            npoly = int(wg.attrs["n_polygons"])
            root = ET.Element("Xdmf", Version="3.0")
            dom = ET.SubElement(root, "Domain")
            coll = ET.SubElement(dom, "Grid", Name="walls", GridType="Collection",
                                 CollectionType="Temporal")
            for k in range(F):
                g = ET.SubElement(coll, "Grid", Name=f"walls_{int(steps[k])}",
                                  GridType="Uniform")
                ET.SubElement(g, "Time", Value=repr(float(times[k])))
                t = ET.SubElement(g, "Topology", TopologyType="Mixed",
                                  NumberOfElements=str(npoly))
                _hdf_item(t, ref, topo)
                geo = ET.SubElement(g, "Geometry", GeometryType="XYZ")
                _slab(geo, ref, verts, k)
            _write_atomic(wpath, _tostring(root))
    finally:
        if own:
            f.close()
    return xmf_path


# ---- validation ------------------------------------------------------------------------

def _dims(e) -> tuple:
    d = e.get("Dimensions")
    if d is None:
        raise ValueError(f"a <{e.tag}> has no Dimensions")
    return tuple(int(x) for x in d.split())


def _check_hdf(e, base: Path, files: dict, checked: list) -> tuple:
    """Check an HDF DataItem against its dataset; returns (dataset shape, values)."""
    text = (e.text or "").strip()
    if ":" not in text:
        raise ValueError(f"HDF DataItem {text!r} is not 'file:/dataset'")
    fname, dname = text.rsplit(":", 1)
    fpath = (base / fname).resolve()
    if fpath not in files:
        if not fpath.is_file():
            raise ValueError(f"the HDF5 file {fname} (from {base}) does not exist")
        files[fpath] = h5py.File(fpath, "r", locking=False)
    f = files[fpath]
    if dname not in f or not isinstance(f[dname], h5py.Dataset):
        raise ValueError(f"{fname}:{dname} does not exist")
    d = f[dname]
    dims = _dims(e)
    if dims != d.shape:
        raise ValueError(f"{fname}:{dname} has shape {d.shape}, the XDMF says {dims}")
    nt, prec = _number(d.dtype)
    if e.get("NumberType", "Float") != nt or int(e.get("Precision", "4")) != prec:
        raise ValueError(f"{fname}:{dname} is {d.dtype}, the XDMF says "
                         f"{e.get('NumberType')}/{e.get('Precision')}")
    checked.append((dname, d.shape))
    return d.shape


def _check_item(e, base, files, checked) -> int:
    """Check a DataItem (HDF, XML or HyperSlab); returns the number of values."""
    it = e.get("ItemType", "Uniform")
    if it == "HyperSlab":
        kids = e.findall("DataItem")
        if len(kids) != 2:
            raise ValueError("a HyperSlab needs two DataItems (selection, data)")
        sel, data = kids
        shape = _check_hdf(data, base, files, checked)
        rank = len(shape)
        if _dims(sel) != (3, rank):
            raise ValueError(f"HyperSlab selection is {_dims(sel)}, needs (3, {rank})")
        v = [int(x) for x in sel.text.split()]
        if len(v) != 3 * rank:
            raise ValueError("HyperSlab selection has the wrong number of values")
        start, stride, count = v[:rank], v[rank:2 * rank], v[2 * rank:]
        for a in range(rank):
            last = start[a] + stride[a] * (count[a] - 1)
            if start[a] < 0 or count[a] < 1 or stride[a] < 1 or last >= shape[a]:
                raise ValueError(f"HyperSlab {start}/{stride}/{count} leaves the dataset "
                                 f"of shape {shape}")
        total = int(np.prod(count))
        if total != int(np.prod(_dims(e))):
            raise ValueError(f"HyperSlab selects {total} values, declares {_dims(e)}")
        return total
    fmt = e.get("Format", "XML")
    if fmt == "HDF":
        return int(np.prod(_check_hdf(e, base, files, checked)))
    if fmt == "XML":
        vals = (e.text or "").split()
        if len(vals) != int(np.prod(_dims(e))):
            raise ValueError(f"XML DataItem holds {len(vals)} values, declares {_dims(e)}")
        return len(vals)
    raise ValueError(f"DataItem Format {fmt!r} is not checked here")


def validate_xdmf(xmf_path) -> list:
    """Parse an XDMF file written by ``write_xdmf`` and check it: version 3, a Domain
    with a temporal collection of Uniform grids each with a Time, a Topology, an XYZ
    Geometry, and attributes whose sizes match the grid; every referenced HDF5 dataset
    exists with the declared dimensions and number type; every HyperSlab lies inside
    its dataset. Returns the checked (dataset, shape) pairs; raises ValueError naming
    the first problem."""
    xmf_path = Path(xmf_path)
    root = ET.parse(xmf_path).getroot()
    if root.tag != "Xdmf" or root.get("Version") != "3.0":
        raise ValueError(f"{xmf_path}: the root is not <Xdmf Version=\"3.0\">")
    dom = root.find("Domain")
    if dom is None:
        raise ValueError(f"{xmf_path}: no <Domain>")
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
            for g in coll.findall("Grid"):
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
                npts3 = _check_item(geo_items[0], base, files, checked)
                if npts3 % 3:
                    raise ValueError(f"grid {name}: {npts3} coordinates are not XYZ triples")
                npts = npts3 // 3
                tt = topo.get("TopologyType")
                if tt == "Polyvertex":
                    if int(topo.get("NumberOfElements")) != npts:
                        raise ValueError(f"grid {name}: {topo.get('NumberOfElements')} "
                                         f"vertices but {npts} points")
                elif tt == "Mixed":
                    items = topo.findall("DataItem")
                    if len(items) != 1:
                        raise ValueError(f"grid {name}: the Mixed topology needs a DataItem")
                    _check_item(items[0], base, files, checked)
                    _check_mixed(items[0], base, files, int(topo.get("NumberOfElements")),
                                 npts, name)
                else:
                    raise ValueError(f"grid {name}: topology {tt!r} is not checked here")
                for a in g.findall("Attribute"):
                    items = a.findall("DataItem")
                    if len(items) != 1:
                        raise ValueError(f"attribute {a.get('Name')} needs one DataItem")
                    cnt = _check_item(items[0], base, files, checked)
                    comp = {"Scalar": 1, "Vector": 3}.get(a.get("AttributeType"))
                    if comp is None or a.get("Center") != "Node":
                        raise ValueError(f"attribute {a.get('Name')}: only Node Scalar / "
                                         f"Vector attributes are written")
                    if cnt != comp * npts:
                        raise ValueError(f"grid {name}: attribute {a.get('Name')} has {cnt} "
                                         f"values for {npts} points")
            if any(b < a for a, b in zip(times, times[1:])):
                raise ValueError("the times of the collection are not in order")
    finally:
        for f in files.values():
            f.close()
    return checked


def _check_mixed(e, base, files, nelem, npts, name):
    text = e.text.strip()
    fname, dname = text.rsplit(":", 1)
    topo = files[(base / fname).resolve()][dname][()]
    k = 0
    cnt = 0
    while k < len(topo):
        if topo[k] != 3:
            raise ValueError(f"grid {name}: mixed topology code {topo[k]} is not a polygon")
        m = int(topo[k + 1])
        ids = topo[k + 2:k + 2 + m]
        if len(ids) != m or ids.min() < 0 or ids.max() >= npts:
            raise ValueError(f"grid {name}: polygon {cnt} refers to points outside 0..{npts - 1}")
        k += 2 + m
        cnt += 1
    if cnt != nelem:
        raise ValueError(f"grid {name}: {cnt} polygons, NumberOfElements says {nelem}")
