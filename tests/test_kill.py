"""Output that survives a killed run (issue 6).

A simulation process writes an HDF5 trajectory (``sim.output``, a frame every few
steps) and a checkpoint every few frames (``sim.checkpoint_every``); it is killed with
SIGKILL at random moments, several times, and restarted each time from its newest
checkpoint (``Simulation.restart``, then ``hidem.checkpoint.reopen_output`` reopens the
trajectory for append). After each kill:

* the trajectory opens with h5py and holds every frame the process had completed (it
  logs each frame after the writer returned), its steps strictly increasing and equal
  to the first frames of the uninterrupted run, every value bit for bit;
* the checkpoint verifies, is the newest one completed, and restarts into the state
  that the uninterrupted run had at its step.

At the end the continued run equals the uninterrupted one: the final state bit for bit
and the trajectory frame for frame, none lost and none twice.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc

SCRIPT = textwrap.dedent('''
    import os
    import sys
    import numpy as np
    import hidem
    import hidem.checkpoint as hc

    def scene(n):
        mat = hidem.Material(young=5e6, poisson=0.3, density=2500.0, restitution=0.6,
                             friction=0.5, rolling_friction=0.1)
        sim = hidem.Simulation(law="hertz", dt=2.5e-5, gravity=(0.0, 0.0, -9.81))
        k = sim.add_material(mat)
        sim.add_walls(hidem.hexagonal_drum((0, 0, 0), (0, 1, 0), 0.05, 0.06, material=k))
        for w in range(8):
            sim.set_wall_motion(w, angular_velocity=(0.0, 4.0, 0.0))
        sim.add_wall(hidem.Plane((0, 0.027, 0), (0, -1, 0), velocity=(0, -0.02, 0)))
        pos, r = hidem.packing.random_cylinder(n, 0.004, (0, -0.003, 0), (0, 1, 0), 0.042,
                                               0.05, rng=np.random.default_rng(7))
        sim.add_particles(pos, r, material=k)
        return sim

    work, total, frame_every, ck_every, n = sys.argv[1], *map(int, sys.argv[2:6])
    traj, ck = os.path.join(work, "traj.h5"), os.path.join(work, "run.ck")
    log = os.open(os.path.join(work, "log.txt"), os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    if os.path.exists(ck):
        sim = hidem.Simulation.restart(ck)
        hc.reopen_output(sim, traj, every=frame_every)
        os.write(log, f"restart {sim.step}\\n".encode())
    else:
        sim = scene(n)
        sim.output(traj, every=frame_every)
        sim.checkpoint(ck)
    sim.checkpoint_every(ck, every=ck_every)
    # after the writer and the checkpoint of the same step: this frame is complete
    sim.attach(lambda s: os.write(log, f"frame {s.step}\\n".encode()), every=frame_every)
    print("running", sim.step, flush=True)
    sim.run(steps=total - sim.step, progress=False)
    pairs, hist = sim.cards()
    np.savez(os.path.join(work, "final.tmp.npz"), step=sim.step, time=sim.time,
             position=sim.positions, velocity=sim.velocities,
             angular_velocity=sim.angular_velocities, pairs=pairs, history=hist,
             energies=np.array(list(sim.energies().values())))
    os.replace(os.path.join(work, "final.tmp.npz"), os.path.join(work, "final.npz"))
    sim.close()
    os.write(log, b"done\\n")
''')


def _start(script: Path, work: Path, args) -> tuple:
    proc = subprocess.Popen([sys.executable, str(script), str(work)] + [str(a) for a in args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()      # "running <step>": the run loop starts now
    if not line.startswith("running"):
        proc.wait()
        raise AssertionError(f"the simulation process failed to start: {proc.stderr.read()}")
    return proc, time.perf_counter()


def _trajectory(path: Path) -> dict:
    """Every dataset of a trajectory that grows by frame, cut to the frames whose step
    is stored (the step is written last), plus the steps."""
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        steps = f["particles/all/position/step"][()]
        k = len(steps)
        out["steps"] = steps

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and obj.maxshape and obj.maxshape[0] is None \
                    and not name.endswith(("/step", "/time")):
                assert obj.shape[0] >= k, f"{name} holds {obj.shape[0]} < {k} frames"
                out[name] = obj[:k]
        f.visititems(visit)
        # a kill inside a frame's write can leave the time one entry ahead of the steps:
        # the frame is incomplete and, like every reader here, ignored
        out["time"] = f["particles/all/position/time"][:k]
    return out


def _logged_frames(work: Path) -> list:
    text = (work / "log.txt").read_text() if (work / "log.txt").exists() else ""
    return [int(x.split()[1]) for x in text.splitlines() if x.startswith("frame")]


def _run_with_kills(tmp: Path, kills: int, total: int, frame_every: int, ck_every: int,
                    n: int, seed: int) -> dict:
    script = tmp / "sim_script.py"
    script.write_text(SCRIPT)
    args = (total, frame_every, ck_every, n)
    ref_dir = tmp / "reference"
    ref_dir.mkdir()
    proc, t0 = _start(script, ref_dir, args)
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    t_run = time.perf_counter() - t0
    ref = _trajectory(ref_dir / "traj.h5")
    ref_final = dict(np.load(ref_dir / "final.npz"))
    assert list(ref["steps"]) == list(range(0, total + 1, frame_every))

    rng = random.Random(seed)
    work = tmp / "killed"
    work.mkdir()
    done_kills, log = 0, []
    while True:
        proc, t0 = _start(script, work, args)
        if done_kills == kills:
            break
        delay = rng.uniform(0.0, 1.5 * t_run / kills)   # 3/4 of the run on average
        time.sleep(delay)
        if proc.poll() is not None:          # it finished before the kill
            break
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        done_kills += 1
        frames = _logged_frames(work)
        log.append((round(delay, 3), frames[-1] if frames else None))
        what = f"after kill {done_kills} (delay {delay:.3f} s; kills so far {log})"
        # the trajectory opens and holds the completed frames of the reference
        tr = _trajectory(work / "traj.h5")
        k = len(tr["steps"])
        assert np.all(np.diff(tr["steps"]) > 0), f"{what}: steps not increasing"
        assert np.array_equal(tr["steps"], ref["steps"][:k]), f"{what}: wrong steps"
        assert set(frames) <= set(tr["steps"].tolist()), \
            f"{what}: completed frames {sorted(set(frames) - set(tr['steps'].tolist()))} lost"
        for key in ref:
            assert np.array_equal(tr[key], ref[key][:k]), f"{what}: {key} differs"
        # the newest complete checkpoint verifies and restarts into the reference state
        info = hc.info(work / "run.ck")
        newest = max([s for s in frames if s % ck_every == 0], default=0)
        assert info["step"] % ck_every == 0 and info["step"] >= newest, \
            f"{what}: checkpoint at step {info['step']}, but {newest} was completed"
        assert info["step"] in ref["steps"]
        row = list(ref["steps"]).index(info["step"])
        with hidem.Simulation.restart(work / "run.ck") as sim:
            assert sim.step == info["step"]
            assert np.array_equal(sim.positions, ref["particles/all/position/value"][row])
            assert np.array_equal(sim.velocities, ref["particles/all/velocity/value"][row])
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    assert (work / "log.txt").read_text().count("restart") == done_kills
    final = dict(np.load(work / "final.npz"))
    for key in ref_final:
        assert np.array_equal(final[key], ref_final[key]), f"final {key} differs ({log})"
    tr = _trajectory(work / "traj.h5")
    assert set(tr) == set(ref)
    for key in ref:
        assert np.array_equal(tr[key], ref[key]), f"trajectory {key} differs ({log})"
    return {"kills": done_kills, "log": log}


def test_sigkill_at_random_moments(tmp_path):
    """Five kills at random moments, each followed by a restart."""
    out = _run_with_kills(tmp_path, kills=5, total=4000, frame_every=10, ck_every=50,
                          n=250, seed=6)
    assert out["kills"] >= 3, f"too few kills landed in the run: {out['log']}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_many_kills_while_writing_every_step(tmp_path, seed):
    """Thirty kills of a run that writes a frame at every step and a checkpoint every
    five, so that kills land inside HDF5 writes and checkpoint writes."""
    out = _run_with_kills(tmp_path, kills=30, total=3000, frame_every=1, ck_every=5,
                          n=60, seed=seed)
    assert out["kills"] >= 20, f"too few kills landed in the run: {out['log']}"
