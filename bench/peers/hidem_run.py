"""hidem's part of the peer benchmark, run as a separate process (bench/peers_lib.run_hidem).

    python bench/peers/hidem_run.py SCENE.npz OUT.json [OUT_final.npz]
    python bench/peers/hidem_run.py --baseline OUT.json

It builds the scene of ``SCENE.npz`` (written by peers_lib.run_hidem: particles, material,
box of rigid planes, gravity, dt, skin, steps, thermo_every) in hidem on one thread, computes
the first force phase (``prepare``: the set-up, excluded from the timing as the peers' "Loop
time" excludes theirs), then makes ONE ``Simulation.run(steps)`` with an observer that reads
the kinetic and rotational energy every ``thermo_every`` steps (as the peers' thermo output).
The timed seconds are those ``run`` reports (its wall clock around the stepping loop,
observer calls included). The peak RSS of this whole process is taken by the parent
(ru_maxrss of its child), the same way as for LIGGGHTS and LAMMPS.

``--baseline``: import numpy and hidem and create an empty Simulation only (the idle RSS).
Writes the JSON summary to OUT.json and the final positions and velocities to the .npz.
"""
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import hidem  # noqa: E402


def build(z):
    """The Simulation of the scene arrays in the npz ``z``."""
    g = z["gravity"].astype(float)
    sim = hidem.Simulation(law="hertz", dt=float(z["dt"]), skin=float(z["skin"]),
                           gravity=tuple(g), initial_overlap=float(z["initial_overlap"]),
                           check_dt=bool(z["check_dt"]))
    mat = sim.add_material(hidem.Material(young=float(z["young"]), poisson=float(z["poisson"]),
                                          density=float(z["density"]),
                                          restitution=float(z["restitution"]),
                                          friction=float(z["friction"])))
    box = z["box"].astype(float)
    # rigid planes (material None = hidem's material 0: the wall adds no compliance)
    sim.add_walls(hidem.box(box[:, 0], box[:, 1], open_top=bool(z["open_top"]), kind="plane"))
    sim.add_particles(z["pos"], z["radius"], material=mat, velocities=z["vel"])
    return sim


def main(argv):
    if argv[:1] == ["--baseline"]:
        sim = hidem.Simulation(law="hertz")
        sim.close()
        with open(argv[1], "w") as fh:
            json.dump({"baseline": True}, fh)
        return 0
    scene_file, out_json = argv[0], argv[1]
    out_npz = argv[2] if len(argv) > 2 else os.path.splitext(out_json)[0] + "_final.npz"
    t0 = time.perf_counter()
    with np.load(scene_file) as z:
        sim = build(z)
        steps = int(z["steps"])
        every = int(z["thermo_every"])
        z_check_dt = bool(z["check_dt"])
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.prepare()
    prepare_s = time.perf_counter() - t0
    c0 = sim.counts()
    rows = []

    def sample(s):
        e = s.energies()
        rows.append((s.step, e["kinetic"], e["rotational"]))

    sample(sim)
    sim.attach(sample, every=every)
    cpu0 = time.process_time()
    r = sim.run(steps=steps, progress=False)
    cpu = time.process_time() - cpu0
    c = sim.counts()
    mem = sim.memory()
    e = sim.energies()
    np.savez(out_npz, positions=sim.positions, velocities=sim.velocities,
             angular_velocities=sim.angular_velocities)
    core = hidem._core.__file__
    out = {"seconds": r["seconds"], "cpu_seconds": cpu, "steps": r["steps"], "n": sim.n,
           "build_seconds": build_s, "prepare_seconds": prepare_s,
           "thermo": rows, "counts_start": c0, "counts": c, "memory": mem,
           "energy_closure": r["energy_closure"], "energies": e,
           "dt": sim.dt, "skin": sim.skin, "critical_dt": sim.critical_dt,
           "check_dt": bool(z_check_dt), "hidem_file": hidem.__file__, "core_file": core,
           "core_mtime": os.path.getmtime(core), "final_npz": out_npz}
    sim.close()
    with open(out_json, "w") as fh:
        json.dump(out, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
