"""hidem: high-speed Discrete Element Method for spheres.

A Fortran core in the line of HiDEM (Sakaguchi & Nishiura, JAMSTEC 2009): contact
candidate cards in a pointer-based linked list, transient cell sorting, internal division
computed serially; driven from this thin Python layer. SI units throughout.

    import hidem
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    glass = sim.add_material(hidem.GLASS)
    sim.add_walls(hidem.walls.box((0, 0, 0), (0.1, 0.1, 0.2)))
    pos, r = hidem.packing.lattice(1000, 0.002, origin=(0.01, 0.01, 0.01))
    sim.add_particles(pos, r, material=glass)
    sim.run(duration=0.2)
"""

import importlib.util as _ilu
import os as _os

if _ilu.find_spec(__name__ + "._core") is None:
    # run from the repository root, the source folder shadows the installed package
    raise ImportError(
        f"hidem's compiled core (hidem._core) is not in {_os.path.dirname(__file__)}: "
        f"this is hidem's source folder, which shadows the installed hidem when Python "
        f"starts in the repository root. Run from another folder (e.g. `cd tests`), or "
        f"build it in place with `pip install --no-build-isolation -e .` (or `make "
        f"install`, then run outside the root).")

from . import walls
from .errors import HidemError, HidemInstabilityError
from .materials import (ALUMINA, ALUMINIUM_ALLOY, GLASS, SAND, STEEL, Material)
from .bonds import BondMaterial
from .simulation import AUTO_DT_FRACTION, LAWS, Observer, Simulation
from .walls import Cylinder, Plane, Polygon, Sphere, box, hexagonal_drum

try:  # the generators are optional for the core to work
    from . import packing
except ImportError:  # pragma: no cover
    packing = None

__version__ = "0.1.0"

__all__ = [
    "Simulation", "Observer", "Material", "BondMaterial", "HidemError", "HidemInstabilityError",
    "Plane", "Polygon", "Cylinder", "Sphere", "box", "hexagonal_drum", "walls", "packing",
    "GLASS", "STEEL", "ALUMINIUM_ALLOY", "ALUMINA", "SAND", "LAWS", "AUTO_DT_FRACTION",
]
