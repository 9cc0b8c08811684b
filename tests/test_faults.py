"""Faults that must not lose data (issue 17): a full disk under a checkpoint, a trajectory
and the standalone program's snapshots and checkpoints; a read-only file system; the
trajectory file deleted while a run writes it; a flipped byte in a trajectory; Ctrl-C in
the middle of a run.

The full disks are small tmpfs file systems that the tests mount themselves (root only:
skipped with the reason otherwise; CI runs as root) and unmount at the end.
"""

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import hidem
from hidem import HidemError
from hidem.io import program
from hidem.io.hdf5 import read_trajectory

NOSPACE = os.strerror(28)          # "No space left on device"


def _mount(folder: Path, size: int, options: str = "") -> Path:
    if os.geteuid() != 0:
        pytest.skip("a full disk is a small tmpfs that only root can mount (CI runs as root)")
    folder.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (f",{options}" if options else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(folder)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    return folder


@pytest.fixture
def small_fs(tmp_path):
    """mount(size, options) -> a folder on a tmpfs of that many bytes; unmounted after."""
    mounted = []

    def mount(size: int, options: str = "") -> Path:
        f = _mount(tmp_path / f"fs{len(mounted)}", size, options)
        mounted.append(f)
        return f
    yield mount
    for f in mounted:
        # lazy: a file still open in this process does not keep the mount
        subprocess.run(["umount", "-l", str(f)], capture_output=True)


def _scene(n: int = 2000, seed: int = 0) -> hidem.Simulation:
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(hidem.GLASS)
    sim.add_walls(hidem.box((0, 0, 0), (0.05, 0.05, 0.2)))
    pos, r = hidem.packing.random_box(n, 1e-3, (0, 0, 0), (0.05, 0.05, 0.2), rng=seed)
    sim.add_particles(pos, r)
    return sim


def _leftovers(folder: Path) -> list:
    """Empty files and temporary files in folder."""
    return sorted(p.name for p in folder.iterdir()
                  if p.suffix == ".tmp" or (p.is_file() and p.stat().st_size == 0))


# ---------------------------------------------------------------------------------------
# sim.checkpoint on a full disk and a read-only file system
# ---------------------------------------------------------------------------------------

def test_checkpoint_on_a_full_disk_keeps_the_previous_one(tmp_path, small_fs):
    sim = _scene()
    sim.run(steps=20, progress=False)
    size = sim.checkpoint(tmp_path / "probe.bin").stat().st_size
    # room for one checkpoint, not for a second one beside it (the temporary file)
    fs = small_fs(int(1.5 * size) // 4096 * 4096 + 4096)
    path = fs / "run.ckpt"
    sim.checkpoint(path)
    good = path.read_bytes()
    sim.run(steps=20, progress=False)
    with pytest.raises(HidemError) as info:
        sim.checkpoint(path)
    msg = str(info.value)
    assert NOSPACE in msg and str(path) in msg and ".tmp" not in msg, msg
    assert "previous checkpoint there is intact" in msg
    assert path.read_bytes() == good            # the old file, byte for byte
    assert _leftovers(fs) == []                 # no empty file, no .tmp
    back = hidem.Simulation.restart(path)       # and it still restarts
    assert back.step == 20
    back.close()
    sim.close()


def test_checkpoint_on_a_read_only_file_system_names_the_file_and_reason(small_fs):
    fs = small_fs(1 << 20, "ro")
    sim = _scene(50)
    with pytest.raises(HidemError) as info:
        sim.checkpoint(fs / "run.ckpt")
    msg = str(info.value)
    assert str(fs / "run.ckpt") + ":" in msg and os.strerror(30) in msg, msg
    sim.close()


def test_checkpoint_every_on_a_full_disk_stops_the_run_with_the_reason(tmp_path, small_fs):
    sim = _scene()
    size = sim.checkpoint(tmp_path / "probe.bin").stat().st_size
    fs = small_fs(int(1.5 * size) // 4096 * 4096 + 4096)
    sim.checkpoint_every(fs / "run.ckpt", 10)
    with pytest.raises(HidemError, match=NOSPACE):
        sim.run(steps=30, progress=False)
    assert sim.step == 20                       # written at 10, refused at 20
    assert hidem.checkpoint.read(fs / "run.ckpt")["iset"][1] >= 0   # the one at 10 is whole
    assert _leftovers(fs) == []
    sim.close()


# ---------------------------------------------------------------------------------------
# trajectories
# ---------------------------------------------------------------------------------------

def test_trajectory_on_a_full_disk_raises_and_keeps_the_frames_before(small_fs):
    fs = small_fs(4 << 20)
    sim = _scene(1000)
    path = fs / "traj.h5"
    sim.output(path, every=5)
    with pytest.raises(HidemError) as info:
        sim.run(steps=2000, progress=False)
    msg = str(info.value)
    assert NOSPACE in msg and str(path) in msg, msg
    stopped = sim.step
    traj = read_trajectory(path)
    steps = np.asarray(traj["step"])
    assert len(steps) >= 2 and steps[0] == 0
    assert np.array_equal(steps, np.arange(0, 5 * len(steps), 5))
    assert steps[-1] <= stopped
    sim.close()


def test_trajectory_deleted_during_the_run_is_detected(tmp_path):
    sim = _scene(100)
    path = tmp_path / "traj.h5"
    sim.output(path, every=10)

    def delete(s):
        if s.step == 30:
            path.unlink()
    sim.attach(delete, every=10)
    with pytest.raises(HidemError, match=r"traj\.h5 was deleted while the run wrote it"):
        sim.run(steps=100, progress=False)
    assert sim.step == 40                       # stopped at the next frame, not at 100
    sim.close()


def test_a_flipped_byte_in_a_trajectory_is_reported_not_read(tmp_path):
    sim = _scene(200)
    path = tmp_path / "traj.h5"
    w = sim.output(path, every=10)
    sim.run(steps=30, progress=False)
    w.close()
    with h5py.File(path, "r") as f:
        d = f["particles/all/position/value"]
        assert d.fletcher32
        info = d.id.get_chunk_info(0)
        offset = info.byte_offset + info.size // 2
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0x40]))
    with pytest.raises(OSError, match=r"(?i)checksum|filter|can't read"):
        read_trajectory(path)
    sim.close()


# ---------------------------------------------------------------------------------------
# Ctrl-C
# ---------------------------------------------------------------------------------------

def _frames_after_interrupts(tmp_path, interrupt, target: int) -> np.ndarray:
    """Run to ``target`` with a frame at every step, going on after each Ctrl-C; the
    steps of the frames written."""
    sim = _scene(300)
    path = tmp_path / "traj.h5"
    w = sim.output(path, every=1)
    busy = interrupt(sim)             # None, or a thread still sending interrupts
    done = False
    while not done:
        try:
            if sim.step < target:
                sim.run(steps=target - sim.step, progress=False, chunk=7)
            elif busy is None or not busy.is_alive():
                done = True
        except KeyboardInterrupt:
            pass
    w.close()
    steps = np.asarray(read_trajectory(path)["step"])
    sim.close()
    return steps


def test_ctrl_c_from_an_observer_leaves_every_frame_once(tmp_path):
    """SIGINT raised while the observers of a step run (before the writer's turn): the
    writer still writes that step, and the next run starts after it."""
    def interrupt(sim):
        def poke(s):
            if s.step in (13, 29, 44):
                os.kill(os.getpid(), signal.SIGINT)
        # first in the list, so that the writer comes after it
        sim._observers.insert(0, hidem.simulation.Observer(poke, every=1))
    steps = _frames_after_interrupts(tmp_path, interrupt, 60)
    assert np.array_equal(steps, np.arange(61)), steps


def test_ctrl_c_during_the_core_call_leaves_every_frame_once(tmp_path):
    """SIGINT at random moments of the runs (most of a run's time is in the core)."""
    def interrupt(sim):
        def fire():
            rng = np.random.default_rng(1)
            for _ in range(8):
                time.sleep(float(rng.uniform(0.002, 0.02)))
                os.kill(os.getpid(), signal.SIGINT)
        t = threading.Thread(target=fire, daemon=True)
        t.start()
        return t
    steps = _frames_after_interrupts(tmp_path, interrupt, 200)
    assert np.array_equal(steps, np.arange(201)), steps


# ---------------------------------------------------------------------------------------
# the standalone program on a full disk
# ---------------------------------------------------------------------------------------

def test_program_on_a_full_disk_exits_non_zero_and_leaves_no_empty_file(tmp_path, small_fs):
    sim = _scene(2000)
    d = tmp_path / "in"
    program.write_program_input(sim, d, steps=400, output_every=10, checkpoint_every=50)
    snap = 13 + 8 + 8 + 4 + 4 + 2000 * (9 * 8 + 8 + 4) + 80 + 6 * 56   # about 170 kB
    fs = small_fs(6 * snap // 4096 * 4096)
    for f in d.iterdir():
        shutil.copy(f, fs / f.name)
    r = subprocess.run([str(program.program_path()), "run.nml"], cwd=fs,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    assert NOSPACE in r.stderr and "STOP" not in r.stderr, r.stderr
    assert "done" not in r.stdout
    assert _leftovers(fs) == [], _leftovers(fs)
    for p in program.snapshot_paths(fs / "snap"):
        program.read_snapshot(p)               # every snapshot left is whole
    sim.close()
