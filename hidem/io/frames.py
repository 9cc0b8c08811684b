"""Frames: the one dict layout that the writers, readers and the renderer exchange.

A *frame* is a plain dict of NumPy arrays describing the state at one step (SI units):

=================  ==========  ============================================================
key                shape       meaning
=================  ==========  ============================================================
step               int         steps taken
time               float       simulated time [s]
position           (n, 3)      sphere centres [m]
velocity           (n, 3)      [m/s]                    (optional)
angular_velocity   (n, 3)      [rad/s]                  (optional)
force, torque      (n, 3)      contact force [N] and torque [N m] (optional)
radius             (n,)        [m]
mass               (n,)        [kg]                     (optional)
id                 (n,)        persistent particle ids (int32)
material           (n,)        material index, 0-based (int32; optional)
energies           dict        the ledger of ``Simulation.energies`` [J] (optional)
walls              list        one dict per wall (see below; optional)
contacts           dict        i, j, force (m, 3) [N], point (m, 3) [m] (optional)
=================  ==========  ============================================================

A wall dict has the keys of ``Simulation.wall_state``: kind ("plane", "polygon",
"cylinder", "sphere"), material (None = rigid), point [m] (a sphere's centre), normal
(unit; the axis of a cylinder), radius [m], half_length [m] (0 = infinite), inside, velocity [m/s], angular_velocity
[rad/s], center [m], force [N], torque [N m], angle [rad], translation [m], vertices
(k, 3) [m]. Frames read back from files may lack the geometry (a snapshot of the
standalone program holds only angle, translation and force).

``Simulation.snapshot()`` is a frame (without walls and energies), and so are the
results of ``read_snapshot``, ``read_frame`` and ``trajectory_frame``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["FIELDS", "FIELD_UNITS", "ENERGY_KEYS", "WALL_KINDS", "simulation_frame",
           "check_fields", "is_simulation"]

#: per-particle vector fields a trajectory may hold, and their units (in the grammar of
#: H5MD's units module)
FIELD_UNITS = {"position": "m", "velocity": "m s-1", "angular_velocity": "rad s-1",
               "force": "N", "torque": "N m"}
FIELDS = tuple(FIELD_UNITS)
#: the energy ledger, in the core's order (hidem_simulation.f90, e_kinetic ... e_closure)
from .._ledger import ENERGY_KEYS  # noqa: E402  (the one list of names)
WALL_KINDS = ("plane", "polygon", "cylinder", "sphere")


def is_simulation(obj) -> bool:
    """True for a hidem.Simulation (duck-typed: it has wall_state and snapshot)."""
    return hasattr(obj, "wall_state") and hasattr(obj, "snapshot") and hasattr(obj, "handle")


def check_fields(fields: Sequence[str]) -> tuple:
    """Validate a list of per-particle fields; position is always included first."""
    if isinstance(fields, str):
        fields = (fields,)
    out = []
    for f in fields:
        if f not in FIELD_UNITS:
            raise ValueError(f"field {f!r} is unknown: use some of {list(FIELDS)}")
        if f not in out:
            out.append(f)
    if "position" not in out:
        out.insert(0, "position")
    # a stable order: the order of FIELDS
    return tuple(f for f in FIELDS if f in out)


def simulation_frame(sim, fields: Sequence[str] = FIELDS, contacts: bool = False,
                     walls: bool = True, energies: bool = True) -> dict:
    """The present state of a Simulation as a frame dict (see the module docstring).

    Parameters
    ----------
    sim : hidem.Simulation
    fields : per-particle vector fields to read (position is always read)
    contacts : also read the touching contacts (``sim.contacts()``)
    walls, energies : also read the walls' state and the energy ledger
    """
    fields = check_fields(fields)
    readers = {"position": lambda: sim.positions, "velocity": lambda: sim.velocities,
               "angular_velocity": lambda: sim.angular_velocities,
               "force": lambda: sim.forces, "torque": lambda: sim.torques}
    fr = {"step": int(sim.step), "time": float(sim.time)}
    for f in fields:
        fr[f] = np.asarray(readers[f](), dtype=np.float64).reshape(-1, 3)
    fr["radius"] = np.asarray(sim.radii, dtype=np.float64)
    fr["id"] = np.asarray(sim.ids, dtype=np.int32)
    fr["material"] = np.asarray(sim.material_indices, dtype=np.int32)
    fr["mass"] = np.asarray(sim.masses, dtype=np.float64)
    if energies:
        fr["energies"] = dict(sim.energies())
    if walls:
        fr["walls"] = [sim.wall_state(i) for i in range(sim.n_walls)]
    if contacts:
        fr["contacts"] = sim.contacts()
    return fr
