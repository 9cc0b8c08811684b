"""The names of the energy ledger, in the core's order (hidem_state.f90, e_kinetic ...
e_bond_released): the one list Simulation.energies, the frames and the program's
snapshots use."""

ENERGY_KEYS = ("kinetic", "rotational", "elastic", "potential", "damping", "friction",
               "boundary_work", "external_work", "reference", "closure_error",
               "driven_work", "exchange_work", "bond_elastic", "bond_released")
