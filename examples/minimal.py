"""The README's minimal example: pour 1000 spheres into a box, run 0.2 s, print the
Cundall number and the energy ledger's closure (writes out/pour.h5 + .xmf)."""
import hidem

sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
beads = sim.add_material(hidem.Material(young=5e7, poisson=0.25, density=2500.0,
                                        restitution=0.5, friction=0.5))
sim.add_walls(hidem.box((0.0, 0.0, 0.0), (0.03, 0.03, 0.1)))              # metres
pos, r = hidem.packing.random_box(1000, 1e-3, (0.0, 0.0, 0.0), (0.03, 0.03, 0.1), rng=0)
sim.add_particles(pos, r, material=beads)
sim.output("out/pour.h5", every=500)          # HDF5 (H5MD-like) + XDMF for ParaView
result = sim.run(duration=0.2)                # seconds of simulated time
print(result["cundall_number"], sim.energies()["closure_error"])
for name, value in sim.energies().items():    # the whole ledger [J]
    print(f"{name:14s} {value: .4e}")
