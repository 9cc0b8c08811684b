"""Input and output: HDF5 trajectories (H5MD-like) with XDMF, PNG frames, and the files of the standalone program.

=====================  ==================================================================
hidem.io.hdf5          TrajectoryWriter, read_trajectory, read_frame, trajectory_frame,
                       trajectory_info
hidem.io.xdmf          write_xdmf, validate_xdmf (ParaView's view of a trajectory)
hidem.io.render        render_frame (PNG with matplotlib, imported lazily)
hidem.io.program       the standalone program hidem-run: program_path,
                       write_program_input, read_program_input, run_program,
                       read_snapshot, snapshots_to_hdf5, write/read_particle_file
hidem.io.frames        the frame dict that they all exchange
=====================  ==================================================================

File formats: docs/formats.md.
"""

from .frames import simulation_frame
from .hdf5 import (TrajectoryWriter, read_frame, read_trajectory, trajectory_frame,
                   trajectory_info)
from .program import (ProgramResult, program_path, read_particle_file, read_program_input,
                      read_snapshot, run_program, snapshots_to_hdf5, write_particle_file,
                      write_program_input)
from .render import render_frame
from .xdmf import validate_xdmf, write_xdmf

__all__ = [
    "TrajectoryWriter", "read_trajectory", "read_frame", "trajectory_frame",
    "trajectory_info", "write_xdmf", "validate_xdmf", "render_frame", "program_path",
    "write_program_input", "read_program_input", "run_program", "ProgramResult",
    "read_snapshot", "snapshots_to_hdf5", "write_particle_file", "read_particle_file",
    "simulation_frame",
]
