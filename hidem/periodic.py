"""Periodic boundaries and Lees-Edwards shear: the Python face of fortran/hidem_periodic.f90.

``Simulation(periodic=(True, True, False), box=(lo, hi))`` makes the box faces normal to
the periodic axes periodic: a particle leaving through one face re-enters through the
other, and particles near a face meet the periodic images of those near the opposite one.
``Simulation.shear_rate`` (Lees-Edwards, flow along x, gradient along y) slides the images
across the y faces at the shear rate times the box height. SI units. See docs/periodic.md.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from . import _checks as chk
from . import _core
from .errors import call_core

__all__ = ["check_periodic", "PeriodicMixin"]


def check_periodic(periodic, box) -> Optional[tuple]:
    """Validate ``periodic`` (None, or 3 booleans for x, y, z) and ``box`` ((lo, hi), two
    points [m]); returns None (no periodic axis) or (axes, lo, hi) as arrays. Raises
    ValueError naming the bad value and what is allowed."""
    if periodic is None or periodic is False:
        if box is not None:
            raise ValueError(f"box = {chk.shown(box)} is given but periodic is None: the "
                             f"box is the periodic cell, give periodic=(px, py, pz) too")
        return None
    if isinstance(periodic, (str, bytes)) or np.ndim(periodic) != 1 or len(periodic) != 3:
        raise ValueError(f"periodic = {chk.shown(periodic)} must be 3 booleans (x, y, z)")
    axes = [chk.flag(f"periodic[{k}]", v) for k, v in enumerate(periodic)]
    if not any(axes):
        if box is not None:
            raise ValueError("periodic = (False, False, False) with a box: no axis is "
                             "periodic; give periodic=None or make an axis periodic")
        return None
    if box is None:
        raise ValueError(f"periodic = {tuple(axes)} needs box=(lo, hi), the periodic cell "
                         f"[m]")
    try:
        lo, hi = box
    except (TypeError, ValueError):
        raise ValueError(f"box = {chk.shown(box)} must be (lo, hi), two points [m]") from None
    lo = chk.real_array("box lo", lo)
    hi = chk.real_array("box hi", hi)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"box = {chk.shown(box)} must be (lo, hi), two points of 3 "
                         f"coordinates [m]")
    for k in range(3):
        if not (np.isfinite(lo[k]) and np.isfinite(hi[k])):
            raise ValueError(f"box = {chk.shown(box)} must be finite [m]")
        if axes[k] and not hi[k] > lo[k]:
            raise ValueError(f"box along {'xyz'[k]}: lo = {lo[k]:g} m, hi = {hi[k]:g} m "
                             f"must have lo < hi on a periodic axis")
    return np.array(axes), lo.copy(), hi.copy()


class PeriodicMixin:
    """Periodic boundaries and Lees-Edwards shear of a Simulation (hidem_periodic)."""

    def set_periodic(self, periodic, box=None) -> None:
        """Make the axes ``periodic`` (3 booleans; None: none) periodic in the box
        ``(lo, hi)`` [m]. Positions are wrapped into the box at every candidate rebuild,
        and read inside it at any time; ``images`` counts the wraps. The box must be at least 2 (2 r_max + skin) across each
        periodic axis (checked when a run starts). Refused (ValueError, nothing changed)
        for a bad box."""
        spec = check_periodic(periodic, box)
        if spec is None:
            call_core(_core.hd_set_periodic, self.handle, np.zeros(3, np.int32),
                      np.zeros(3), np.zeros(3))
            return
        axes, lo, hi = spec
        call_core(_core.hd_set_periodic, self.handle, axes.astype(np.int32), lo, hi)

    def _periodic_state(self):
        return call_core(_core.hd_get_periodic, self.handle)

    @property
    def periodic(self) -> tuple:
        """Which of x, y, z are periodic (3 booleans)."""
        axis = self._periodic_state()[0]
        return tuple(bool(a) for a in axis)

    @property
    def box(self) -> Optional[tuple]:
        """The periodic cell (lo, hi) [m] (zeros on the non-periodic axes), or None."""
        axis, lo, hi, _, _ = self._periodic_state()
        if not np.any(axis):
            return None
        return np.array(lo), np.array(hi)

    @property
    def shear_rate(self) -> float:
        """Lees-Edwards shear rate du_x/dy [1/s] (0: off). Needs x and y periodic; the
        images across the y faces slide along x at shear_rate * L_y and carry that
        velocity offset, so a homogeneous shear flow u_x = shear_rate * y develops."""
        return float(self._periodic_state()[3])

    @shear_rate.setter
    def shear_rate(self, value) -> None:
        rate = chk.real("shear_rate", value, unit="1/s")
        call_core(_core.hd_set_shear, self.handle, rate)

    @property
    def shear_offset(self) -> float:
        """The Lees-Edwards image offset [m]: x displacement of the image across the upper
        y face (shear_rate L_y t, taken back into [-L_x/2, L_x/2] at each candidate
        rebuild)."""
        return float(self._periodic_state()[4])

    @property
    def images(self) -> np.ndarray:
        """Periodic image counts (n, 3), int: box lengths added to each particle's
        position by the wraps (unwrapped position = position + images * box length)."""
        img, _ = call_core(_core.hd_get_images, self.handle, self.n)
        return img.T.copy()

    @property
    def unwrapped_positions(self) -> np.ndarray:
        """Positions (n, 3) [m] with the periodic wraps undone (position + images L).
        Under Lees-Edwards shear the x shifts of y crossings are not included."""
        pos = self.positions
        axis, lo, hi, _, _ = self._periodic_state()
        length = np.where(np.asarray(axis) != 0, np.asarray(hi) - np.asarray(lo), 0.0)
        return pos + self.images * length
