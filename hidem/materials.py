"""Materials of particles and walls (SI units)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, astuple

import numpy as np

from .errors import shown

__all__ = ["Material", "GLASS", "STEEL", "ALUMINIUM_ALLOY", "ALUMINA", "SAND"]


def _check(mat, name: str, rule: str, test) -> None:
    """Refuse (ValueError) a property that is not a finite real number (Python or NumPy,
    not a bool) passing ``test``; store a valid one as a float."""
    value = getattr(mat, name)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"Material.{name} = {value!r} must be a real number, {rule} (not "
                         f"{type(value).__name__})")
    v = float(value)
    if not math.isfinite(v) or not test(v):
        raise ValueError(f"Material.{name} = {shown(value)} {rule}")
    object.__setattr__(mat, name, v)


@dataclass(frozen=True)
class Material:
    """A material for particles and walls.

    Parameters
    ----------
    young : float
        Young modulus E [Pa] (Hertz law), > 0.
    poisson : float
        Poisson ratio nu [-], in (-1, 0.5).
    density : float
        Density rho [kg/m^3], > 0.
    restitution : float
        Normal coefficient of restitution e [-], in (0, 1]. Both contact laws reproduce it
        exactly for a binary impact (the damping is found from it, see docs/physics.md).
    friction : float
        Coulomb sliding friction mu [-], >= 0. 0 makes the contact frictionless: no
        tangential history is kept.
    rolling_friction : float
        Rolling friction mu_r [-], >= 0 (elastic-plastic spring model, EPSD2).
    kn : float
        Normal stiffness [N/m] of the linear law, > 0 (unused by Hertz).
    kt_ratio : float
        Tangential to normal stiffness ratio of the linear law [-], >= 0 (default 2/7).

    Pairs of different materials combine as: 1/E* = sum (1 - nu^2)/E, 1/G* = sum
    (2 - nu)/G, kn harmonic mean, e, mu and mu_r geometric means.
    """

    young: float = 1.0e7
    poisson: float = 0.25
    density: float = 2500.0
    restitution: float = 0.5
    friction: float = 0.5
    rolling_friction: float = 0.0
    kn: float = 1.0e4
    kt_ratio: float = 2.0 / 7.0

    def __post_init__(self):
        _check(self, "young", "must be finite and > 0 [Pa]", lambda v: v > 0)
        _check(self, "poisson", "must be in (-1, 0.5)", lambda v: -1 < v < 0.5)
        _check(self, "density", "must be finite and > 0 [kg/m^3]", lambda v: v > 0)
        _check(self, "restitution", "must be in (0, 1]", lambda v: 0 < v <= 1)
        _check(self, "friction", "must be finite and >= 0", lambda v: v >= 0)
        _check(self, "rolling_friction", "must be finite and >= 0",
               lambda v: v >= 0)
        _check(self, "kn", "must be finite and > 0 [N/m]", lambda v: v > 0)
        _check(self, "kt_ratio", "must be finite and >= 0", lambda v: v >= 0)

    def as_row(self) -> tuple:
        """The eight properties in the core's order."""
        return astuple(self)

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.young / (2.0 * (1.0 + self.poisson))


#: soda-lime glass beads (Chung & Ooi 2011, test 1)
GLASS = Material(young=48e9, poisson=0.20, density=2800.0, restitution=0.9, friction=0.35)
#: steel (Chung & Ooi 2011 steel properties)
STEEL = Material(young=208e9, poisson=0.30, density=7850.0, restitution=0.9, friction=0.3)
#: aluminium alloy (Chung & Ooi 2011, test 2)
ALUMINIUM_ALLOY = Material(young=70e9, poisson=0.30, density=2699.0, restitution=0.9,
                           friction=0.3)
#: aluminium oxide (Chung & Ooi 2011, test 3)
ALUMINA = Material(young=380e9, poisson=0.23, density=4000.0, restitution=0.9,
                   friction=0.3)
#: a soft "numerical sand" for fast granular-flow runs (softened modulus)
SAND = Material(young=5e7, poisson=0.25, density=2650.0, restitution=0.5, friction=0.5)
