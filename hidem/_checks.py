"""The Python layer's input checks: one rule per kind of value, one wording per rule.

Every public call checks its arguments here before it changes anything, so that a bad
value is refused (ValueError naming the parameter, the value and the rule) with the state
left as it was. Numbers are Python or NumPy ints and floats of any width; booleans are not
numbers here (``dt=True`` is a mistake, not one second), and NumPy strings, complex
values and objects are refused by name rather than cast.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

import numpy as np

from .errors import shown

__all__ = ["INT32_MAX", "MAX_REGIONS", "real", "integer", "flag", "real_array", "int_array", "flag_array",
           "path_arg", "index"]

#: the core's integers are int32
INT32_MAX = 2**31 - 1
#: most sub-regions of the internal division in all, for the Python layer and the
#: program's namelist alike (the core counts them in int32, and laying out more than this
#: is minutes of work for no gain at any particle count)
MAX_REGIONS = 10**6


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _kind(v) -> str:
    return type(v).__name__


def real(name: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False,
         unit: str = "") -> float:
    """``value`` as a float: a finite real number (int or float, Python or NumPy, not a
    bool) within [lo, hi] (open ends where asked). Raises ValueError naming ``name``."""
    u = f" [{unit}]" if unit else ""
    rule = _range_rule(lo, hi, lo_open, hi_open)
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} = {shown(value)} must be a real number{u} ({rule}), not "
                         f"{_kind(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} = {shown(value)} must be finite{u} ({rule})")
    if (lo is not None and (v < lo or (lo_open and v == lo))) or \
            (hi is not None and (v > hi or (hi_open and v == hi))):
        raise ValueError(f"{name} = {shown(value)} must be {rule}{u}")
    return v


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _range_rule(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return "finite"


def integer(name: str, value, *, lo=None, hi=INT32_MAX, unit: str = "") -> int:
    """``value`` as an int: a Python or NumPy integer (not a bool, not a float, even an
    integral one) within [lo, hi] (hi defaults to the core's int32 limit)."""
    u = f" [{unit}]" if unit else ""
    rule = _range_rule(lo, hi, False, False)
    if _is_bool(value) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} = {shown(value)} must be an integer{u} ({rule}), not "
                         f"{_kind(value)}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} = {shown(value)} must be an integer {rule}{u}")
    return v


def flag(name: str, value, *, none_ok: bool = False):
    """``value`` as a bool: True or False (Python or NumPy), or None where allowed; a
    string such as "no" or a number is refused rather than read by its truth."""
    if value is None and none_ok:
        return None
    if not _is_bool(value):
        alt = ", or None" if none_ok else ""
        raise ValueError(f"{name} = {shown(value)} must be True or False{alt}, not "
                         f"{_kind(value)}")
    return bool(value)


def _asarray(name: str, a, what: str) -> np.ndarray:
    if isinstance(a, (str, bytes)):
        raise ValueError(f"{name} = {shown(a)} must be {what}, not {_kind(a)}")
    try:
        return np.asarray(a)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be {what}: {e}") from None


def real_array(name: str, a) -> np.ndarray:
    """``a`` as a float64 array (no copy when it already is one): its elements must be
    real numbers (ints or floats); booleans, complex values, strings and objects are
    refused (they would be cast, or cast with only a warning)."""
    arr = _asarray(name, a, "real numbers")
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers, got an array of "
                         f"{_dtype_words(arr.dtype)}")
    return arr.astype(np.float64, copy=False)


def int_array(name: str, a, *, lo=None, hi=INT32_MAX) -> np.ndarray:
    """``a`` as an int64 array of integers within [lo, hi]: integer dtypes, or floats
    that are all whole numbers; fractions and values beyond the range are refused (the
    core keeps int32: 2^32 + 7 would be stored as 7)."""
    arr = _asarray(name, a, "integers")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.floor(arr)):
            bad = arr[~(np.isfinite(arr) & (arr == np.floor(arr)))].ravel()[0]
            raise ValueError(f"{name} must be integers, got {float(bad)!r}")
        if arr.size and (arr.max() > 2.0**62 or arr.min() < -2.0**62):
            bad = arr.ravel()[np.argmax(np.abs(arr.ravel()))]
            raise ValueError(f"{name}: {float(bad)!r} is beyond the range {lo}..{hi}")
        arr = arr.astype(np.int64)
    elif arr.dtype.kind == "u":
        if arr.size and arr.max() > np.iinfo(np.int64).max:
            raise ValueError(f"{name}: {int(arr.max())} is beyond the range {lo}..{hi}")
        arr = arr.astype(np.int64)
    elif arr.dtype.kind == "i":
        arr = arr.astype(np.int64, copy=False)
    else:
        raise ValueError(f"{name} must be integers, got an array of "
                         f"{_dtype_words(arr.dtype)}")
    if arr.size:
        if lo is not None and arr.min() < lo:
            raise ValueError(f"{name}: {int(arr.min())} is below {lo} (allowed {lo}..{hi})")
        if hi is not None and arr.max() > hi:
            raise ValueError(f"{name}: {int(arr.max())} is above {hi} (allowed {lo}..{hi})")
    return arr


def flag_array(name: str, a) -> np.ndarray:
    """``a`` as a bool array: booleans, or integers that are all 0 or 1."""
    arr = _asarray(name, a, "True/False values")
    if arr.dtype.kind == "b":
        return arr
    if arr.dtype.kind in "iu" and (arr.size == 0 or np.all((arr == 0) | (arr == 1))):
        return arr.astype(bool)
    raise ValueError(f"{name} must be True/False values (or 0/1), got "
                     f"{shown(a)}" if arr.size <= 8 else
                     f"{name} must be True/False values (or 0/1), got an array of "
                     f"{_dtype_words(arr.dtype)}")


def _dtype_words(dt: np.dtype) -> str:
    return {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
            "O": "Python objects", "M": "dates", "m": "time spans", "V": "records"} \
        .get(dt.kind, f"dtype {dt}")


def path_arg(name: str, path) -> Path:
    """``path`` as a Path: a non-empty str or os.PathLike of one line."""
    if not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise ValueError(f"{name} = {path!r}: give a file name (str or os.PathLike)")
    p = Path(path)
    if "\n" in str(p) or "\0" in str(p):
        raise ValueError(f"{name} = {path!r}: a file name is one line, without NUL")
    return p


def index(name: str, value, count: int, what: str) -> int:
    """``value`` as an index 0 <= value < count of one of ``count`` things."""
    if _is_bool(value) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} = {shown(value)} must be an integer index of a {what} "
                         f"(0..{count - 1}), not {_kind(value)}")
    v = int(value)
    if not 0 <= v < count:
        have = f"0..{count - 1}" if count else "none yet"
        raise ValueError(f"{what} {shown(value)} does not exist (there are {count}: {have})")
    return v


def writable_folder(name: str, path: Path) -> Path:
    """The folder of ``path``, checked to be an existing folder (not a regular file
    somewhere on the way). Returns it."""
    folder = path.parent if str(path.parent) else Path(".")
    for p in [folder, *folder.parents]:
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"{name} = {str(path)!r}: {p} is a file, not a folder")
            break
    return folder
