"""Rough plates of prescribed spheres and a normal-stress servo (SI units).

A plate is a set of prescribed (``fixed``) spheres moved together: the core moves each by
its kept velocity every step, ignoring the forces on it, and ``Plate.force`` sums the
contact forces the free spheres put on them. ``NormalStressServo`` holds the normal
stress on a plate between chunks of a run (an observer, hidem.Simulation.attach): every
``every`` steps it sets the plate's normal velocity to

    v_n = (F_n - sigma A) / c,

F_n the force of the layer on the plate along the outward normal, c [N s/m] the servo's
damping. Over one interval T = every dt the plate moves v_n T, which changes F_n by
-k v_n T for a layer of normal stiffness k [N/m], so the error is multiplied by
(1 - k T / c) per interval: stable for c > k T / 2, without overshoot for c >= k T. The
default c = 2 k T halves the error each interval and stays stable for a layer up to 4
times stiffer than k. k comes from the contact stiffness at the target stress
(``layer_stiffness``: Hertz spheres in columns, an estimate within that margin for
random packings). While the layer does not touch the plate (no force on it) the plate
closes in at ``approach_speed`` [m/s] instead, when given. The interval must
also be longer than the time the layer takes to answer, a few wave transit times
2 H / c_wave (``wave_time``); a shorter one makes the measured force lag and the loop
ring. Used by the gouge scene (issue 22); docs/periodic.md.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from . import _checks as chk

__all__ = ["Plate", "NormalStressServo", "layer_stiffness", "wave_time"]


def layer_stiffness(young: float, poisson: float, radius: float, stress: float,
                    area: float, height: float) -> float:
    """Normal stiffness [N/m] of a layer of equal Hertz spheres (Young's modulus [Pa],
    Poisson's ratio, radius [m]) of ``height`` [m] under ``stress`` [Pa] over ``area``
    [m^2], taken as columns of touching spheres in series: per contact the force
    f = stress (2r)^2 and the Hertz stiffness 3/2 f / delta with
    f = 4/3 E* sqrt(R*) delta^(3/2) (E* = E / (2 (1 - nu^2)), R* = r / 2)."""
    for name, v in (("young", young), ("radius", radius), ("stress", stress),
                    ("area", area), ("height", height)):
        chk.real(name, v, lo=0, lo_open=True)
    estar = young / (2.0 * (1.0 - poisson ** 2))
    f = stress * (2.0 * radius) ** 2
    delta = (3.0 * f / (4.0 * estar * math.sqrt(radius / 2.0))) ** (2.0 / 3.0)
    kc = 1.5 * f / delta
    columns = area / (2.0 * radius) ** 2
    layers = max(height / (2.0 * radius), 1.0)
    return kc * columns / layers


def wave_time(stiffness: float, mass: float) -> float:
    """Time [s] a layer of normal ``stiffness`` [N/m] and ``mass`` [kg] takes to answer a
    plate's move: the quarter period of its lowest mode, pi/2 sqrt(m / k)."""
    chk.real("stiffness", stiffness, lo=0, lo_open=True)
    chk.real("mass", mass, lo=0, lo_open=True)
    return 0.5 * math.pi * math.sqrt(mass / stiffness)


class Plate:
    """Prescribed spheres ``indices`` of ``sim`` moved together (a rough plate)."""

    def __init__(self, sim, indices: Sequence[int]):
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1 or len(idx) == 0:
            raise ValueError("a plate needs a non-empty list of sphere indices")
        if idx.min() < 0 or idx.max() >= sim.n or len(np.unique(idx)) != len(idx):
            raise ValueError(f"plate indices must be distinct and in [0, {sim.n})")
        if not np.all(sim.fixed[idx]):
            raise ValueError("plate spheres must be prescribed (added with fixed=True)")
        self.sim, self.indices = sim, idx

    @property
    def velocity(self) -> np.ndarray:
        """The plate's velocity [m/s] (that of its first sphere; all move alike)."""
        return self.sim.velocities[self.indices[0]].copy()

    @velocity.setter
    def velocity(self, v) -> None:
        v = chk.real_array("plate velocity", v)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"plate velocity {v!r} must be 3 finite numbers [m/s]")
        vel = self.sim.velocities
        vel[self.indices] = v
        self.sim.velocities = vel

    @property
    def force(self) -> np.ndarray:
        """Sum of the contact forces [N] on the plate's spheres (the layer's push)."""
        return self.sim.forces[self.indices].sum(axis=0)

    @property
    def position(self) -> np.ndarray:
        """Mean unwrapped position [m] of the plate's spheres."""
        return self.sim.unwrapped_positions[self.indices].mean(axis=0)


class NormalStressServo:
    """Hold the normal stress on ``plate`` (outward normal ``axis`` 0, 1, 2 and ``sign``
    +1 or -1) at ``stress`` [Pa] over ``area`` [m^2]: every ``every`` steps the plate's
    normal velocity becomes (F_n - stress area) / damping (``approach_speed`` [m/s]
    inwards while nothing touches it, when given). ``damping`` [N s/m] must lie
    above k T / 2 (stiffness k [N/m], T = every dt): refused otherwise, naming the stable
    range. Attach it with ``sim.attach(servo, every=servo.every)``; the plate's other
    velocity components (its shear) are kept."""

    def __init__(self, plate: Plate, stress: float, area: float, stiffness: float,
                 every: int, axis: int = 1, sign: int = 1, damping: float | None = None,
                 approach_speed: float | None = None):
        self.stress = chk.real("stress", stress, lo=0, unit="Pa")
        self.area = chk.real("area", area, lo=0, lo_open=True, unit="m^2")
        k = chk.real("stiffness", stiffness, lo=0, lo_open=True, unit="N/m")
        self.every = chk.integer("every", every, lo=1, unit="steps")
        self.axis = chk.integer("axis", axis, lo=0, hi=2)
        if sign not in (1, -1):
            raise ValueError(f"sign = {sign!r} must be +1 or -1 (the outward normal)")
        self.sign = sign
        t = self.every * plate.sim.dt
        lo = 0.5 * k * t
        if damping is None:
            damping = 4.0 * lo
        self.damping = chk.real("damping", damping, lo=0, lo_open=True, unit="N s/m")
        if self.damping <= lo:
            raise ValueError(f"servo damping = {self.damping:g} N s/m is unstable: with "
                             f"stiffness {k:g} N/m and an interval of {self.every} steps "
                             f"({t:g} s) it must be > k T / 2 = {lo:g} N s/m (no overshoot "
                             f"from k T = {2 * lo:g}; default 2 k T = {4 * lo:g})")
        self.approach_speed = None if approach_speed is None else \
            chk.real("approach_speed", approach_speed, lo=0, lo_open=True, unit="m/s")
        self.plate, self.stiffness = plate, k
        self.history: list = []

    def error(self) -> float:
        """F_n - stress area [N] now (positive: the layer pushes harder than asked)."""
        return self.sign * float(self.plate.force[self.axis]) - self.stress * self.area

    def __call__(self, sim) -> None:
        e = self.error()
        v = self.plate.velocity
        vn = e / self.damping
        if self.approach_speed is not None and e <= -self.stress * self.area:
            vn = -self.approach_speed           # nothing touches the plate yet
        v[self.axis] = self.sign * vn
        self.plate.velocity = v
        self.history.append((sim.time, e + self.stress * self.area, float(v[self.axis])))
