"""hidem's trajectories against the H5MD 1.1 specification.

The checker below is written from the specification (H5MD 1.1.0, "H5MD metadata",
"Modules", "Particles group", "Simulation box", "Time-dependent data"; the units module
1.0.0, "Unit system definition", "Unit attribute", "Unit string", "The SI unit system"),
not from hidem's writer: it walks any file and lists every deviation it finds.
"""

from __future__ import annotations

import getpass
import re

import h5py
import numpy as np
import pytest

import hidem
from hidem.io import TrajectoryWriter, read_trajectory

SOFT = hidem.Material(young=5e6, poisson=0.25, density=2500.0, restitution=0.6,
                      friction=0.4, kn=2e3)

# ---- the units module's grammar ---------------------------------------------------------

#: unit symbols of the "SI" system of the units module (table "Unit symbols"), constants
_SYMBOLS = {"m", "Ang", "L", "s", "Hz", "kg", "g", "u", "N", "dyn", "Pa", "bar", "atm",
            "poise", "J", "cal", "erg", "eV", "W", "K", "mol", "A", "C", "V", "cd", "rad",
            "degree", "pi", "kB", "Nav", "c", "e"}
#: SI prefixes (table "SI prefixes")
_PREFIXES = ("E", "P", "T", "G", "M", "k", "h", "da", "d", "c", "m", "u", "n", "p", "f",
             "a")
_NUMBER = re.compile(r"^[0-9]+(\.[0-9]+)?([+-][0-9]+)?$")
_FACTOR = re.compile(r"^([A-Za-z]+)([+-][1-9][0-9]*)?$")


def _symbol(word: str):
    """The unit symbol of ``word`` (a symbol, or an SI prefix and a symbol), else None."""
    if word in _SYMBOLS:
        return word
    for p in _PREFIXES:
        if word.startswith(p) and word[len(p):] in _SYMBOLS:
            return word[len(p):] if word[len(p):] not in ("kg",) else None
    return None


def unit_errors(unit: str) -> list:
    """What is wrong with a unit string: factors separated by one space; a unit factor is
    a symbol (with an optional SI prefix) with an optional non-zero signed integer power,
    each symbol at most once; at most one number, and only first."""
    errs = []
    words = unit.split(" ")
    seen = set()
    for i, w in enumerate(words):
        if _NUMBER.match(w):
            if i != 0:
                errs.append(f"{unit!r}: the number {w!r} is not the first factor")
            continue
        m = _FACTOR.match(w)
        sym = _symbol(m.group(1)) if m else None
        if sym is None:
            errs.append(f"{unit!r}: {w!r} is no unit factor of the SI system")
        elif sym in seen:
            errs.append(f"{unit!r}: the symbol {sym!r} occurs twice")
        else:
            seen.add(sym)
    return errs


def _is_fixed_scalar_string(obj, name) -> bool:
    if name not in obj.attrs:
        return False
    a = obj.attrs.get_id(name)
    return (a.get_type().get_class() == h5py.h5t.STRING and not a.get_type().is_variable_str()
            and a.shape == ())


def _is_int(dset) -> bool:
    return dset.dtype.kind in "iu"


def h5md_errors(path) -> list:
    """Every deviation from H5MD 1.1 (and its units module) found in the file."""
    errs = []
    with h5py.File(path, "r", locking=False) as f:
        # file format: version 2 of the superblock or later is recommended
        sb = f.id.get_create_plist().get_version()[0]
        if sb < 2:
            errs.append(f"superblock version {sb}: H5MD recommends file format 2 or later")
        if "h5md" not in f:
            return errs + ["no /h5md group (mandatory)"]
        h = f["h5md"]
        v = h.attrs.get("version")
        if v is None or np.shape(v) != (2,) or np.asarray(v).dtype.kind not in "iu":
            errs.append(f"/h5md version {v!r} is not Integer[2]")
        elif list(v) != [1, 1]:
            errs.append(f"/h5md version {list(v)}: this checks 1.1")
        for grp, names in (("author", ("name",)), ("creator", ("name", "version"))):
            if grp not in h:
                errs.append(f"/h5md/{grp} is missing")
                continue
            for n in names:
                if not _is_fixed_scalar_string(h[grp], n):
                    errs.append(f"/h5md/{grp}/{n} is not a fixed-length scalar string")
        if "author" in h and "email" in h["author"].attrs:
            if not _is_fixed_scalar_string(h["author"], "email"):
                errs.append("/h5md/author/email is not a fixed-length scalar string")
            e = h["author"].attrs["email"]
            e = e.decode() if isinstance(e, bytes) else str(e)
            if not re.match(r"^[^@\s]+@[^@\s]+\.[^@\s]+$", e):
                errs.append(f"/h5md/author/email {e!r} is not email@domain.tld")
        units_declared = False
        if "modules" in h:
            for name, mod in h["modules"].items():
                mv = mod.attrs.get("version")
                if mv is None or np.shape(mv) != (2,) or np.asarray(mv).dtype.kind not in "iu":
                    errs.append(f"module {name}: version is not Integer[2]")
                if name == "units":
                    units_declared = True
                    a = mod.attrs.get_id("system") if "system" in mod.attrs else None
                    if a is None or a.shape != () or not a.get_type().is_variable_str():
                        errs.append("module units: system is not a scalar VL string")
        # every unit attribute: scalar VL ASCII, in the grammar; the module declared
        units = []
        f.visititems(lambda name, obj: units.append((name, obj))
                     if "unit" in obj.attrs else None)
        if units and not units_declared:
            errs.append("unit attributes present but the units module is not declared")
        for name, obj in units:
            a = obj.attrs.get_id("unit")
            t = a.get_type()
            if a.shape != () or t.get_class() != h5py.h5t.STRING or not t.is_variable_str() \
                    or t.get_cset() != h5py.h5t.CSET_ASCII:
                errs.append(f"/{name}: unit is not a scalar VL ASCII string")
            u = obj.attrs["unit"]
            errs += [f"/{name}: {e}" for e in
                     unit_errors(u.decode() if isinstance(u, bytes) else str(u))]
        # particles: a box in each group; elements time-dependent or not
        if "particles" in f:
            for gname, g in f["particles"].items():
                errs += _particles_errors(f"/particles/{gname}", g)
        if "observables" in f:
            errs += _observables_errors("/observables", f["observables"])
    return errs


def _element_errors(path, obj, n=None) -> list:
    """A time-dependent element (step, time, value) or a time-independent dataset."""
    errs = []
    if isinstance(obj, h5py.Dataset):
        if n is not None and obj.shape[:1] != (n,):
            errs.append(f"{path}: shape {obj.shape}, the group has {n} particles")
        return errs
    if "value" not in obj or "step" not in obj:
        return [f"{path}: a time-dependent element needs step and value"]
    step, value = obj["step"], obj["value"]
    if not _is_int(step):
        errs.append(f"{path}/step is not Integer")
    if step.ndim == 1:                               # explicit storage
        if value.shape[0] != step.shape[0]:
            errs.append(f"{path}: value has {value.shape[0]} rows, step {step.shape[0]}")
        s = step[()]
        if np.any(np.diff(s) <= 0):
            errs.append(f"{path}/step is not monotonically increasing")
        if "time" in obj:
            t = obj["time"]
            if t.shape != step.shape or t.dtype.kind not in "fiu":
                errs.append(f"{path}/time does not match step")
            elif np.any(np.diff(t[()]) < 0):
                errs.append(f"{path}/time is not monotonically increasing")
    elif step.ndim != 0:
        errs.append(f"{path}/step is neither [variable] nor scalar")
    if n is not None and (value.ndim < 2 or value.shape[1] != n):
        errs.append(f"{path}/value has shape {value.shape}, the group has {n} particles")
    return errs


def _particles_errors(path, g) -> list:
    errs = []
    if "box" not in g:
        return [f"{path}: no box (mandatory in each particles group)"]
    box = g["box"]
    d = box.attrs.get("dimension")
    if d is None or np.shape(d) != () or np.asarray(d).dtype.kind not in "iu":
        errs.append(f"{path}/box: dimension is not a scalar Integer")
        d = 3
    b = box.attrs.get_id("boundary") if "boundary" in box.attrs else None
    if b is None or b.shape != (int(d),) or b.get_type().get_class() != h5py.h5t.STRING \
            or b.get_type().is_variable_str():
        errs.append(f"{path}/box: boundary is not a fixed-length String[{d}]")
    else:
        vals = [x.decode() if isinstance(x, bytes) else str(x) for x in box.attrs["boundary"]]
        if any(x not in ("periodic", "none") for x in vals):
            errs.append(f"{path}/box: boundary {vals} holds values other than periodic/none")
        if "periodic" in vals and "edges" not in box:
            errs.append(f"{path}/box: periodic without edges")
    n = None
    if "position" in g:
        pv = g["position"]["value"] if isinstance(g["position"], h5py.Group) else g["position"]
        n = pv.shape[1] if isinstance(g["position"], h5py.Group) else pv.shape[0]
        if pv.shape[-1] != int(d):
            errs.append(f"{path}/position: vectors of {pv.shape[-1]}, dimension {d}")
    for name, obj in g.items():
        if name == "box":
            continue
        errs += _element_errors(f"{path}/{name}", obj, n)
        data = obj if isinstance(obj, h5py.Dataset) else obj.get("value")
        if data is None:
            continue
        if name in ("species", "id", "image") and data.dtype.kind not in "iu":
            errs.append(f"{path}/{name} is not Integer")
        if name in ("mass",) and data.dtype.kind != "f":
            errs.append(f"{path}/{name} is not Float")
        if name == "id" and isinstance(obj, h5py.Dataset) and \
                len(np.unique(obj[()])) != obj.shape[0]:
            errs.append(f"{path}/id is not unique")
    if "image" in g and "position" not in g:
        errs.append(f"{path}: image without position")
    return errs


def _observables_errors(path, g) -> list:
    errs = []
    for name, obj in g.items():
        if isinstance(obj, h5py.Group) and "value" not in obj:
            errs += _observables_errors(f"{path}/{name}", obj)    # a subgroup
        else:
            errs += _element_errors(f"{path}/{name}", obj)
    return errs


# ---- the checker itself -----------------------------------------------------------------

def test_checker_finds_known_deviations(tmp_path):
    """The checker reports each deviation of the issue in a file built to have them (the
    layout hidem wrote before: program as author, VL strings, no units module, "m/s")."""
    assert unit_errors("m s-1") == [] and unit_errors("kg m-3") == []
    assert unit_errors("um+2 s-1") == [] and unit_errors("10+3 m") == []
    assert unit_errors("N m") == [] and unit_errors("rad s-1") == []
    for bad in ("m/s", "kg/m^3", "m s-1 m", "s 60", "m  s"):
        assert unit_errors(bad), bad
    p = tmp_path / "old.h5"
    with h5py.File(p, "w") as f:                      # HDF5's default: superblock 0
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1], dtype=np.int32)
        h.create_group("author").attrs["name"] = "hidem"          # variable length
        c = h.create_group("creator")
        c.attrs["name"] = "hidem"
        c.attrs["version"] = "0.1.0"
        part = f.create_group("particles/all")
        box = part.create_group("box")
        box.attrs["dimension"] = 3
        box.attrs["boundary"] = np.array([b"none"] * 3)
        v = part.create_dataset("velocity/value", data=np.zeros((2, 4, 3)))
        v.attrs["unit"] = "m/s"
        part.create_dataset("velocity/step", data=np.array([0, 0]))
    errs = "\n".join(h5md_errors(p))
    for msg in ("superblock version 0", "author/name is not a fixed-length",
                "creator/version is not a fixed-length", "units module is not declared",
                "'m/s'", "not monotonically increasing"):
        assert msg in errs, msg


def _scene():
    sim = hidem.Simulation(law="hertz", gravity=(0.0, 0.0, -9.81))
    m = sim.add_material(SOFT)
    sim.add_material(hidem.Material(young=1e7, density=3000.0))
    sim.add_walls(hidem.box((0.0, 0.0, 0.0), (0.02, 0.02, 0.02)))
    pos, r = hidem.packing.lattice(27, 1e-3, origin=(0.005, 0.005, 0.005),
                                   spacing=2.2e-3, shape=(3, 3, 3))
    sim.add_particles(pos, r, material=(np.arange(27) % 2) + m)
    return sim


def test_trajectory_conforms_to_h5md_1_1(tmp_path):
    sim = _scene()
    p = tmp_path / "t.h5"
    w = sim.output(p, every=10, fields=("position", "velocity", "angular_velocity",
                                        "force", "torque"),
                   contact_forces=True, author="Ada Lovelace")
    sim.run(steps=30, progress=False)
    w.close()
    assert h5md_errors(p) == []
    with h5py.File(p, "r") as f:
        assert f["h5md/author"].attrs["name"] == b"Ada Lovelace"
        assert f["h5md/creator"].attrs["name"] == b"hidem"
        part = f["particles/all"]
        assert "species" in part and "material" not in part
        assert part["velocity/value"].attrs["unit"] == "m s-1"
        assert f["parameters/materials/density"].attrs["unit"] == "kg m-3"
        # mass: rho 4/3 pi r^3 of each particle's material
        rho = np.array([SOFT.density, 3000.0])[sim.material_indices]
        np.testing.assert_allclose(part["mass"][()], rho * 4.0 / 3.0 * np.pi * sim.radii ** 3,
                                   rtol=1e-14)
        assert np.array_equal(part["mass"][()], sim.masses)
    # the reader gives the material index back under its old name
    tr = read_trajectory(p)
    assert np.array_equal(tr["material"], sim.material_indices)
    assert np.array_equal(tr["mass"], sim.masses)


def test_author_defaults_to_login_and_is_checked(tmp_path):
    sim = _scene()
    w = sim.output(tmp_path / "a.h5", every=10)
    w.close()
    try:
        login = getpass.getuser()
    except Exception:
        login = "unknown"
    with h5py.File(tmp_path / "a.h5", "r") as f:
        assert f["h5md/author"].attrs["name"].decode() == login
        assert "email" not in f["h5md/author"].attrs
    n_obs = len(sim._observers)
    for bad, msg in (({"author": ""}, "author = ''"), ({"author": 3}, "author = 3"),
                     ({"email": "nobody"}, "email = 'nobody'")):
        with pytest.raises(ValueError, match=msg):
            if "email" in bad:
                TrajectoryWriter(tmp_path / "b.h5", sim, **bad)
            else:
                sim.output(tmp_path / "b.h5", every=10, **bad)
        assert not (tmp_path / "b.h5").exists() and len(sim._observers) == n_obs
    w = TrajectoryWriter(tmp_path / "c.h5", sim, author="A. B.", email="ab@example.org")
    w.write(sim)
    w.close()
    assert h5md_errors(tmp_path / "c.h5") == []


def test_converted_program_output_conforms(tmp_path):
    """The standalone program's snapshots converted to HDF5 (``hidem convert``) conform
    too, with masses from the input's densities."""
    from hidem.io import program
    sim = _scene()
    nml = program.write_program_input(sim, tmp_path / "run", steps=20, output_every=10)
    program.run_program(nml, timeout=120)
    h5 = program.snapshots_to_hdf5(str(tmp_path / "run" / "snap_*.bin"),
                                   tmp_path / "run" / "run.h5")
    assert h5md_errors(h5) == []
    assert read_trajectory(h5)["frames"] == 3
    with h5py.File(h5, "r") as f:
        np.testing.assert_allclose(f["particles/all/mass"][()], sim.masses, rtol=1e-14)
