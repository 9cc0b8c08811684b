"""Input and output: HDF5 trajectories (H5MD-like) with XDMF, PNG frames, and the files of the standalone program."""
