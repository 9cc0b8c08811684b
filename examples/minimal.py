"""The minimal hidem script: pour 1000 glass-like spheres into a box, run, print energies."""
import hidem

sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
beads = sim.add_material(hidem.Material(young=5e7, poisson=0.25, density=2500.0,
                                        restitution=0.5, friction=0.5))
sim.add_walls(hidem.box((0.0, 0.0, 0.0), (0.03, 0.03, 0.1)))             # metres
pos, r = hidem.packing.random_box(1000, 1e-3, (0.0, 0.0, 0.0), (0.03, 0.03, 0.1), rng=0)
sim.add_particles(pos, r, material=beads)
result = sim.run(duration=0.2)                                            # seconds
print(f"{result['steps']} steps, Cundall number {result['cundall_number']:.3g}")
for name, value in sim.energies().items():
    print(f"{name:14s} {value: .4e} J")
