"""Checkpoint and restart (issue 6): a restarted run continues bit for bit.

One frictional scene with rolling friction: a rotating hexagonal drum (8 polygon walls)
and a piston (a plane) moving along the drum axis; the piston is steered by an observer
inside the first chunk and the drum's spin is changed between chunks, both before the
checkpoint. The reference runs N steps in one process. Every other path ends at step N
and must equal it exactly (np.array_equal): positions, velocities, angular velocities,
the contact cards with their history, the clock, the energy ledger and the walls:

* Python: checkpoint at N/2, restart in a new process, N/2 more;
* Python -> program: the program restarts the Python checkpoint (``restart_file``);
* program -> Python: the program continues a Python checkpoint from N/4 and writes its
  own checkpoint at N/2, which a new Python process continues;
* program -> program, and the program alone from its namelist input;
* each with and without the internal division (regions = (2, 2, 2)).

Then the refusals: corrupt (every single byte flipped), truncated (every length) and
other-version files, a contact law the history cannot continue; and the HDF5
conversion (bin -> h5 -> bin byte for byte).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc
from hidem import _core
from hidem.errors import HidemError, call_core
from hidem.io.program import read_snapshot, run_program, write_program_input

N = 1600                     # steps of the whole run (N/4 and N/2 are chunk ends)
DRUM_R, DRUM_L = 0.05, 0.06  # [m]
R_BALL = 0.004               # [m]
DT = 2.5e-5                  # [s], about 0.2 of the critical step of the scene
RESTART_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import hidem
    ck, steps, out, ck_out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
    sim = hidem.Simulation.restart(ck)
    sim.run(steps=steps, progress=False)
    sim.checkpoint(ck_out)
""")


def scene(regions=1, n=250) -> hidem.Simulation:
    """The test scene at step 0 (see the module docstring)."""
    mat = hidem.Material(young=5e6, poisson=0.3, density=2500.0, restitution=0.6,
                         friction=0.5, rolling_friction=0.1)
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81),
                           regions=regions)
    k = sim.add_material(mat)
    sim.add_walls(hidem.hexagonal_drum((0, 0, 0), (0, 1, 0), DRUM_R, DRUM_L, material=k))
    for w in range(8):
        sim.set_wall_motion(w, angular_velocity=(0.0, 4.0, 0.0))
    # the piston: a plane facing -y, entering from the +y cap
    sim.add_wall(hidem.Plane((0, 0.45 * DRUM_L, 0), (0, -1, 0), velocity=(0, -0.05, 0)))
    rng = np.random.default_rng(6)
    pos, r = hidem.packing.random_cylinder(n, R_BALL, (0, -0.05 * DRUM_L, 0), (0, 1, 0),
                                           0.85 * DRUM_R, 0.85 * DRUM_L, rng=rng)
    sim.add_particles(pos, r, material=k)
    # a fixed step: dt="auto" is resolved anew at the start of every run() call (it
    # follows the speeds), so a run split into two calls differs even without a restart
    sim.dt = DT
    return sim


def first_chunks(sim: hidem.Simulation) -> None:
    """Steps 0 .. N/4 with the steering: the piston reverses at N/8 (an observer inside
    the run), the drum turns the other way at N/4 (between chunks)."""
    def steer(s):
        if s.step == N // 8:
            s.set_wall_motion(8, velocity=(0.0, 0.03, 0.0))
    obs = sim.attach(steer, every=N // 8)
    sim.run(steps=N // 4, progress=False)
    sim.detach(obs)
    for w in range(8):
        sim.set_wall_motion(w, angular_velocity=(0.0, -3.0, 0.0))


def state(sim: hidem.Simulation) -> dict:
    """Everything compared, as arrays."""
    pairs, hist = sim.cards()
    walls = []
    for w in range(sim.n_walls):
        st = sim.wall_state(w)
        walls.append(np.concatenate([np.ravel(st[k]) for k in (
            "point", "normal", "velocity", "angular_velocity", "center", "force",
            "torque", "angle", "translation", "vertices")]))
    return {"step": np.array(sim.step), "time": np.array(sim.time),
            "position": sim.positions, "velocity": sim.velocities,
            "angular_velocity": sim.angular_velocities, "pairs": pairs, "history": hist,
            "energies": np.array(list(sim.energies().values())),
            "walls": np.concatenate(walls), "counts": np.array(
                [v for k, v in sim.counts().items()
                 if k not in ("pair_contacts", "wall_contacts")])}


def assert_same(got: dict, ref: dict, what: str) -> None:
    bad = [k for k in ref if not np.array_equal(got[k], ref[k])]
    assert not bad, f"{what}: differs from the straight run in {bad}"


def state_of(path) -> dict:
    """The state in a checkpoint. prepare() builds the pair table that the elastic
    energy needs (it computes nothing else here: the forces are in the file); the
    touching-contact counters are those of the last force phase, 0 until a step."""
    with hidem.Simulation.restart(path) as sim:
        sim.prepare()
        return state(sim)


def run_python(tmp: Path, ck: Path, steps: int, ck_out: Path) -> None:
    script = tmp / "restart_script.py"
    script.write_text(RESTART_SCRIPT)
    p = subprocess.run([sys.executable, str(script), str(ck), str(steps), "-", str(ck_out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"the restart process failed ({p.returncode}): {p.stderr}"


def run_prog(tmp: Path, ck: Path, steps: int, name: str, checkpoint_every: int):
    d = tmp / name
    nml = hc.write_restart_input(ck, d, steps, prefix="snap",
                                 checkpoint_every=checkpoint_every,
                                 checkpoint_file="ck.bin")
    res = run_program(nml, timeout=300)
    return read_snapshot(res.final), d / "ck.bin"


@pytest.fixture(scope="module", params=[1, (2, 2, 2)], ids=["undivided", "regions222"])
def case(request, tmp_path_factory):
    """The straight reference and the Python checkpoints at N/4 and N/2."""
    tmp = tmp_path_factory.mktemp(f"ck{request.param_index}")
    ref = scene(request.param)
    first_chunks(ref)
    ref.run(steps=3 * N // 4, progress=False)
    split = scene(request.param)
    first_chunks(split)
    split.checkpoint(tmp / "quarter.ck")
    split.run(steps=N // 4, progress=False)
    split.checkpoint(tmp / "half.ck")
    out = {"tmp": tmp, "ref": state(ref), "quarter": tmp / "quarter.ck",
           "half": tmp / "half.ck", "regions": request.param}
    ref.close()
    split.close()
    return out


# ---- bit-identical continuation ----------------------------------------------------------

def test_python_restart_in_new_process(case):
    tmp = case["tmp"]
    run_python(tmp, case["half"], N // 2, tmp / "py_py_end.ck")
    assert_same(state_of(tmp / "py_py_end.ck"), case["ref"], "Python -> Python")


def test_python_checkpoint_restarted_by_program(case):
    tmp = case["tmp"]
    snap, ck = run_prog(tmp, case["half"], N // 2, "py_prog", checkpoint_every=N // 2)
    ref = case["ref"]
    assert snap["step"] == N
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(snap[k], ref[k]), f"Python -> program: {k} differs"
    # the snapshot holds the ledger's first ten entries (the features' ones are in the
    # checkpoint, compared below)
    se = np.array(list(snap["energies"].values()))
    assert np.array_equal(se, ref["energies"][:len(se)])
    # the program's checkpoint at step N holds the cards and their history
    assert hc.info(ck)["step"] == N
    assert_same(state_of(ck), ref, "Python -> program (its final checkpoint)")


@pytest.fixture(scope="module")
def program_half(case):
    """The program continues the Python checkpoint at N/4 and checkpoints at N/2."""
    snap, ck = run_prog(case["tmp"], case["quarter"], N // 4, "prog_half",
                        checkpoint_every=N // 2)
    assert hc.info(ck)["step"] == N // 2
    return ck


def test_program_checkpoint_restarted_by_python(case, program_half):
    tmp = case["tmp"]
    run_python(tmp, program_half, N // 2, tmp / "prog_py_end.ck")
    assert_same(state_of(tmp / "prog_py_end.ck"), case["ref"], "program -> Python")


def test_program_restarts_program(case, program_half):
    ref = case["ref"]
    straight, ck1 = run_prog(case["tmp"], case["quarter"], 3 * N // 4, "prog_straight",
                             checkpoint_every=N)
    split, ck2 = run_prog(case["tmp"], program_half, N // 2, "prog_prog",
                          checkpoint_every=N)
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(split[k], straight[k]), f"program -> program: {k} differs"
    assert_same(state_of(ck1), ref, "program, straight from N/4")
    assert_same(state_of(ck2), ref, "program -> program")


@pytest.mark.parametrize("regions", [1, (2, 2, 2)], ids=["undivided", "regions222"])
def test_program_alone_from_its_input(tmp_path, regions):
    """No Python checkpoint: the program's own namelist start, checkpoint at N/2 and
    restart_file (the program cannot steer, so the wall motion stays constant)."""
    sim = scene(regions)
    write_program_input(sim, tmp_path / "a", steps=N // 2, checkpoint_every=N // 2,
                        checkpoint_file="ck.bin")
    write_program_input(sim, tmp_path / "b", steps=N, checkpoint_every=N,
                        checkpoint_file="ck.bin")
    run_program(tmp_path / "a" / "run.nml", timeout=300)
    straight = read_snapshot(run_program(tmp_path / "b" / "run.nml", timeout=300).final)
    split, ck = run_prog(tmp_path, tmp_path / "a" / "ck.bin", N // 2, "c",
                         checkpoint_every=N)
    for k in ("position", "velocity", "angular_velocity", "time"):
        assert np.array_equal(split[k], straight[k]), f"program restart: {k} differs"
    assert split["step"] == straight["step"] == N
    assert_same(state_of(ck), state_of(tmp_path / "b" / "ck.bin"), "program restart")
    # and the Python engine agrees with the program on the same scene
    sim.run(steps=N, progress=False)
    assert_same(state(sim), state_of(tmp_path / "b" / "ck.bin"), "Python vs program")
    sim.close()


def test_hdf5_round_trip_is_byte_identical_and_restarts(case, tmp_path):
    h5 = hc.to_hdf5(case["half"], tmp_path / "half.h5")
    back = hc.from_hdf5(h5, tmp_path / "back.ck")
    assert back.read_bytes() == Path(case["half"]).read_bytes()
    with h5py.File(h5, "r") as f:
        assert f.attrs["hidem_checkpoint_hdf5_version"] == hc.HDF5_VERSION
        assert f.attrs["checkpoint_version"] == hc.CHECKPOINT_VERSION
        assert f["header"].attrs["step"] == N // 2
        # the core keeps the particles in its own order; user_index maps to the user's
        pos = np.empty((len(f["particles/position"]), 3))
        pos[f["particles/user_index"][()] - 1] = f["particles/position"][()]
        hist = f["cards/history"][()]
        assert f["particles/position"].attrs["unit"] == "m"
        assert ("division" in f) == (case["regions"] != 1)
    with hidem.Simulation.restart(back) as sim:
        assert np.array_equal(sim.positions, pos)
        assert np.array_equal(sim.cards()[1], hist)
        assert np.abs(hist[:, :3]).max() > 0, "the scene should have tangential history"
        assert np.abs(hist[:, 3:]).max() > 0, "the scene should have rolling history"
        sim.run(steps=N // 2, progress=False)
        assert_same(state(sim), case["ref"], "Python restart of bin -> h5 -> bin")


# ---- the Python side after a restart -------------------------------------------------------

def test_restart_rebuilds_the_python_side(tmp_path):
    sim = hidem.Simulation(law="linear", dt=2e-5, skin=7e-4, gravity=(0.1, 0.0, -3.0),
                           regions=(1, 2, 1), max_overlap=0.3, initial_overlap=0.02,
                           rotation=False)
    sim.set_central_gravity((0.0, 0.0, -1.0), mu=0.5)
    a = sim.add_material(hidem.Material(kn=2e4, friction=0.4, rolling_friction=0.05))
    b = sim.add_material(hidem.Material(kn=3e4, friction=0.2, density=3000.0))
    sim.add_walls(hidem.hexagonal_drum((0, 0, 0), (0, 1, 0), 0.05, 0.06, material=b))
    sim.add_wall(hidem.Cylinder((0, 0, 0), (0, 1, 0), 0.2, half_length=0.1,
                                velocity=(0.0, 0.0, 0.01)))
    sim.add_wall(hidem.Sphere((0.0, 0.0, -0.025), 0.005, material=a))
    sim.add_wall(hidem.Plane((0, 0, -0.04), (0, 0, 1), velocity=(0, 0, 0.02)))
    for w in range(8):
        sim.set_wall_motion(w, angular_velocity=(0.0, 2.0, 0.0))
    pos, r = hidem.packing.random_cylinder(60, 0.003, (0, 0, 0.015), (0, 1, 0), 0.02, 0.04,
                                           rng=np.random.default_rng(2))
    sim.add_particles(pos, r, material=np.arange(60) % 2)
    sim.run(steps=200, progress=False)
    sim.checkpoint(tmp_path / "s.ck")
    other = sim.positions
    with hidem.Simulation.restart(tmp_path / "s.ck") as new:
        assert new.handle != sim.handle
        old_st, new_st = sim.settings(), new.settings()
        for k in old_st:
            if k == "central":
                for kk in old_st[k]:
                    assert np.array_equal(new_st[k][kk], old_st[k][kk]), f"central {kk}"
            else:
                assert np.array_equal(new_st[k], old_st[k]), f"settings()[{k!r}]"
        assert new.materials == sim.materials
        assert new.rotation is False
        assert [type(w) for w in new.walls] == [type(w) for w in sim.walls]
        for w in range(sim.n_walls):
            o, n_ = sim.wall_state(w), new.wall_state(w)
            for k in o:
                assert np.array_equal(n_[k], o[k]), f"wall {w}: {k}"
        assert np.array_equal(new.material_indices, sim.material_indices)
        assert new.step == sim.step == 200 and new.time == sim.time
        # the two go on alike; the first is not disturbed by the second
        new.run(steps=100, progress=False)
        assert np.array_equal(sim.positions, other)
        sim.run(steps=100, progress=False)
        assert_same(state(new), state(sim), "restarted linear-law scene")
    sim.close()


def test_changing_the_law_after_restart_is_refused(case):
    with hidem.Simulation.restart(case["half"]) as sim:
        assert sim.counts()["cards"] > 0 and sim.counts()["history_per_card"] == 6
        with pytest.raises(HidemError, match="contact law cannot change"):
            call_core(_core.hd_set_law, sim.handle, hidem.LAWS["linear"])
        sim.run(steps=10, progress=False)   # still fine, still hertz
        assert sim.law == "hertz"
    with pytest.raises(HidemError, match=r"law='linear'.*'hertz'.*contact law cannot change"):
        hidem.Simulation.restart(case["half"], law="linear")
    with hidem.Simulation.restart(case["half"], law="hertz") as sim:  # the same law: fine
        assert sim.law == "hertz"
    with pytest.raises(ValueError, match="'hooke'"):
        hidem.Simulation.restart(case["half"], law="hooke")


# ---- refusals ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_ck(tmp_path_factory):
    """A small checkpoint with cards, history, walls and the division."""
    tmp = tmp_path_factory.mktemp("small")
    sim = scene((2, 2, 2), n=24)
    sim.run(steps=4000, progress=False)
    assert sim.counts()["cards"] > 0 and np.abs(sim.cards()[1]).max() > 0
    sim.checkpoint(tmp / "small.ck")
    st = state(sim)
    sim.close()
    assert hc.read(tmp / "small.ck")["division"] is not None
    return tmp / "small.ck", st


def _loaded_scene():
    """A simulation with a state of its own, to show that a refused read leaves it."""
    sim = scene(1, n=30)
    sim.run(steps=50, progress=False)
    return sim


FLIP_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import hidem
    from hidem import _core
    from hidem.errors import call_core, HidemError
    src, bad, start = sys.argv[1], sys.argv[2], int(sys.argv[3])
    offsets = [int(x) for x in open(sys.argv[4]).read().split()]
    raw = open(src, "rb").read()
    probe = hidem.Simulation.restart(src)
    before = (probe.positions, probe.velocities, probe.cards()[1], probe.step)
    for i in offsets[start:]:
        b = bytearray(raw)
        b[i] ^= 0x5A
        with open(bad, "wb") as f:
            f.write(b)
        print("try", i, flush=True)
        try:
            call_core(_core.hd_checkpoint_read, probe.handle, bad)
            print("accepted", i, flush=True)
            probe.close()
            probe = hidem.Simulation.restart(src)
        except HidemError as e:
            print("refused", i, int("refused" in str(e) and bad in str(e)), flush=True)
    after = (probe.positions, probe.velocities, probe.cards()[1], probe.step)
    print("unchanged", int(all(np.array_equal(x, y) for x, y in zip(before, after))),
          flush=True)
""")


def _scan_core_flips(src: Path, tmp: Path, offsets, watchdog: float = 5.0) -> dict:
    """Flip each byte of ``src`` at ``offsets`` in turn and let the core read it, in a
    subprocess watched for hangs (a read that does not return within ``watchdog``
    seconds is recorded and the scan goes on after it)."""
    import queue
    import threading
    script = tmp / "flip_script.py"
    script.write_text(FLIP_SCRIPT)
    offsets = list(offsets)
    (tmp / "offsets.txt").write_text(" ".join(map(str, offsets)))
    out = {"accepted": [], "hung": [], "bad_message": [], "unchanged": True}
    start, size = 0, len(offsets)
    while start < size:
        proc = subprocess.Popen([sys.executable, str(script), str(src), str(tmp / "f.ck"),
                                 str(start), str(tmp / "offsets.txt")],
                                stdout=subprocess.PIPE, text=True)
        lines: queue.Queue = queue.Queue()

        def pump(src, q):     # this process's lines into this process's queue, then ""
            for x in src:
                q.put(x)
            q.put("")
        threading.Thread(target=pump, args=(proc.stdout, lines), daemon=True).start()
        current, first = offsets[start], True
        while True:
            try:
                line = lines.get(timeout=60.0 if first else watchdog)  # start-up: imports
                first = False
            except queue.Empty:
                proc.kill()
                proc.wait()
                out["hung"].append(current)
                start = offsets.index(current) + 1
                break
            word = line.split()
            if not word:
                proc.wait()
                assert proc.returncode == 0, f"the flip scan crashed near byte {current}"
                start = size
                break
            if word[0] == "try":
                current = int(word[1])
            elif word[0] == "accepted":
                out["accepted"].append(int(word[1]))
            elif word[0] == "refused" and word[2] != "1":
                out["bad_message"].append(int(word[1]))
            elif word[0] == "unchanged":
                out["unchanged"] = out["unchanged"] and word[1] == "1"
    return out


def _flip_offsets(path: Path, every: bool) -> list:
    """Byte offsets to corrupt: all of them, or (``every`` False) every byte of the
    header, of the division's header and of the trailer plus every 31st byte."""
    size = path.stat().st_size
    if every:
        return list(range(size))
    d = hc.read(path)
    n, nreg = int(d["iset"][2]), int(np.prod(d["iset"][5:8]))
    dv = d["division"]
    tail = 24 + 4 * (2 * (nreg + 1) + n + len(dv["halo_list"])) if dv is not None else 24
    keep = set(range(12 + 8 * 48)) | set(range(size - 24, size)) | set(range(0, size, 31))
    if dv is not None:
        keep |= set(range(size - tail - 16, size - tail))
    return sorted(keep)


def _check_flips(path: Path, tmp: Path, every: bool) -> None:
    raw = path.read_bytes()
    bad = tmp / "bad.ck"
    missed_py = []
    for i in _flip_offsets(path, True):
        b = bytearray(raw)
        b[i] ^= 0x5A
        bad.write_bytes(bytes(b))
        try:
            hc.read(bad)
            missed_py.append(i)
        except HidemError as e:
            assert "refused" in str(e)
    assert not missed_py, f"hidem.checkpoint.read accepted flips at bytes {missed_py}"
    scan = _scan_core_flips(path, tmp, _flip_offsets(path, every))
    assert not scan["accepted"], (f"the core accepted a checkpoint with a flipped byte at "
                                  f"{scan['accepted']} of {len(raw)}")
    assert not scan["hung"], (f"the core's checkpoint_read did not return (> 5 s) for a "
                              f"flipped byte at {scan['hung']} of {len(raw)}")
    assert not scan["bad_message"], f"refusals not naming the file: {scan['bad_message']}"
    assert scan["unchanged"], "a refused read changed the simulation it was aimed at"


def test_flipped_bytes_are_refused(small_ck, tmp_path):
    """Single-byte corruptions are refused by the Python reader (every byte) and by the
    core (every byte of the headers and the trailer, every 31st elsewhere), which must
    neither accept nor hang on them; a refused read leaves its simulation as it was."""
    _check_flips(small_ck[0], tmp_path, every=False)


@pytest.mark.slow
def test_every_flipped_byte_is_refused_by_the_core(small_ck, tmp_path):
    _check_flips(small_ck[0], tmp_path, every=True)


def test_corrupt_checkpoint_refused_by_restart(small_ck, tmp_path):
    path, _ = small_ck
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 1
    bad = tmp_path / "bad.ck"
    bad.write_bytes(bytes(raw))
    with pytest.raises(HidemError, match=r"cannot restart from .*bad\.ck.*checksum"):
        hidem.Simulation.restart(bad)
    with pytest.raises(HidemError, match="checksum"):
        hc.to_hdf5(bad, tmp_path / "bad.h5")
    assert not (tmp_path / "bad.h5").exists()


def test_truncations_are_refused(small_ck, tmp_path):
    path, _ = small_ck
    raw = path.read_bytes()
    cut = tmp_path / "cut.ck"
    probe = _loaded_scene()
    before = state(probe)
    # every length in the headers and the last 64 bytes, every 7th elsewhere
    for k in sorted(set(range(0, 500)) | set(range(0, len(raw), 7))
                    | set(range(len(raw) - 64, len(raw)))):
        cut.write_bytes(raw[:k])
        with pytest.raises(HidemError, match="refused|truncated|not a hidem checkpoint"):
            call_core(_core.hd_checkpoint_read, probe.handle, str(cut))
        with pytest.raises(HidemError, match="refused"):
            hc.read(cut)
    assert_same(state(probe), before, "a simulation after refused reads")
    probe.close()
    cut.write_bytes(raw[:len(raw) - 3])
    with pytest.raises(HidemError, match="truncated"):
        hidem.Simulation.restart(cut)
    cut.write_bytes(raw + b"\0")     # trailing bytes: the Python reader refuses
    with pytest.raises(HidemError, match="after its end marker"):
        hc.read(cut)


def test_other_version_is_refused(small_ck, tmp_path):
    path, _ = small_ck
    raw = bytearray(path.read_bytes())
    assert raw[:8] == hc.MAGIC
    assert int(np.frombuffer(bytes(raw[8:12]), "<i4")[0]) == hc.CHECKPOINT_VERSION
    nxt = hc.CHECKPOINT_VERSION + 1
    raw[8:12] = np.array([nxt], "<i4").tobytes()
    vn = tmp_path / "vnext.ck"
    vn.write_bytes(bytes(raw))
    with pytest.raises(HidemError, match=rf"checkpoint version {nxt} cannot be read.*"
                                         rf"versions 1 to {hc.CHECKPOINT_VERSION}"):
        hidem.Simulation.restart(vn)
    with pytest.raises(HidemError, match=rf"version {nxt} cannot be read"):
        hc.read(vn)
    # the program refuses it too
    nml = hc.write_restart_input(vn, tmp_path / "p", 10)
    with pytest.raises(HidemError, match=f"version {nxt}"):
        run_program(nml, timeout=60)
    # and an HDF5 checkpoint of another layout version
    h5 = hc.to_hdf5(path, tmp_path / "s.h5")
    with h5py.File(h5, "a") as f:
        f.attrs["hidem_checkpoint_hdf5_version"] = hc.HDF5_VERSION + 1
    with pytest.raises(HidemError, match=f"hidem_checkpoint_hdf5_version {hc.HDF5_VERSION + 1}"):
        hc.from_hdf5(h5, tmp_path / "x.ck")
    assert not (tmp_path / "x.ck").exists()


def test_version_1_checkpoint_is_still_read(small_ck, tmp_path):
    """A version-1 file (no card pool layout: the cards are laid out in chain order)
    restarts, in the core and in the Python reader, with every card and its history."""
    path, _ = small_ck
    d = hc.read(path)
    d["version"] = 1
    d["pool"] = None
    v1 = hc.write_raw(d, tmp_path / "v1.ck")
    assert hc.read(v1)["version"] == 1
    with hidem.Simulation.restart(path) as a, hidem.Simulation.restart(v1) as b:
        pa, ha = a.cards()
        pb, hb = b.cards()
        assert np.array_equal(pa, pb) and np.array_equal(ha, hb)
        assert np.array_equal(a.positions, b.positions)


def test_missing_file_and_bad_arguments(tmp_path):
    with pytest.raises(HidemError, match=r"nope\.ck does not exist"):
        hidem.Simulation.restart(tmp_path / "nope.ck")
    sim = scene(1, n=10)
    with pytest.raises(ValueError, match="does not exist"):
        sim.checkpoint(tmp_path / "no" / "such" / "dir" / "a.ck")
    with pytest.raises(ValueError, match="every = 0"):
        sim.checkpoint_every(tmp_path / "a.ck", every=0)
    with pytest.raises(ValueError, match="path = 3"):
        sim.checkpoint(3)
    with pytest.raises(ValueError, match="steps = -1"):
        hc.write_restart_input(tmp_path / "a.ck", tmp_path, -1)
    sim.close()


# ---- atomic writes and checkpoint_every ------------------------------------------------

def test_checkpoint_every_writes_at_multiples(tmp_path):
    sim = scene(1, n=40)
    ck = tmp_path / "run.ck"
    seen = []
    sim.checkpoint_every(ck, every=70)
    sim.attach(lambda s: seen.append(hc.info(ck)["step"]), every=70)
    sim.run(steps=300, progress=False)
    assert seen == [70, 140, 210, 280]
    assert hc.info(ck)["step"] == 280
    assert not (tmp_path / "run.ck.tmp").exists()
    assert sorted(os.listdir(tmp_path)) == ["run.ck"]
    sim.close()


def test_failed_write_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    sim = scene(1, n=40)
    ck = tmp_path / "run.ck"
    sim.checkpoint(ck)
    old = ck.read_bytes()
    sim.run(steps=20, progress=False)
    real = _core.hd_checkpoint_write

    def half_written(h, path):
        real(h, path)
        with open(path, "r+b") as fh:      # a write that stopped half way
            fh.truncate(os.path.getsize(path) // 2)
        return 4, b"disk full (simulated)"

    monkeypatch.setattr(_core, "hd_checkpoint_write", half_written)
    with pytest.raises(HidemError, match="disk full"):
        sim.checkpoint(ck)
    assert ck.read_bytes() == old
    assert not (tmp_path / "run.ck.tmp").exists()
    monkeypatch.undo()
    sim.checkpoint(ck)
    assert hc.info(ck)["step"] == 20
    sim.close()


def test_hdf5_edits_travel_back(small_ck, tmp_path):
    """HDF5 for transfer: a value changed there reaches the restart (checksum anew)."""
    path, st = small_ck
    h5 = hc.to_hdf5(path, tmp_path / "s.h5")
    with h5py.File(h5, "a") as f:
        v = f["particles/velocity"]
        row = int(np.flatnonzero(f["particles/user_index"][()] == 1)[0])   # particle 0
        v[row] = v[row] + np.array([0.0, 0.0, 0.25])
    hc.from_hdf5(h5, tmp_path / "edited.ck")
    with hidem.Simulation.restart(tmp_path / "edited.ck") as sim:
        want = st["velocity"].copy()
        want[0, 2] += 0.25
        assert np.array_equal(sim.velocities, want)
        assert math.isfinite(sim.run(steps=5, progress=False)["energy_closure"])


def test_restart_keeps_sort_every(tmp_path):
    """The spatial sort changes round-off, so its period must survive a restart."""
    ref = scene(1, n=120)
    ref.sort_every = 300
    call_core(_core.hd_set_sort, ref.handle, 300)
    ref.run(steps=500, progress=False)
    ref.checkpoint(tmp_path / "s.ck")
    ref.run(steps=1500, progress=False)
    with hidem.Simulation.restart(tmp_path / "s.ck") as new:
        assert new.sort_every == 300
        new.run(steps=1500, progress=False)
        assert_same(state(new), state(ref), "restart with sort_every=300")
    ref.close()


def test_restarted_state_lists_its_contacts_and_runs_the_same(tmp_path):
    """contacts() of a restarted simulation: the contacts the run had when it wrote the
    checkpoint (the cards are rebuilt by the prepare contacts() does first), and asking
    for them changes nothing that follows (the run prepares the same way itself)."""
    from hidem import scenes
    sim = scenes.dense_box(500, cache_dir=tmp_path)
    sim.run(steps=50, progress=False)
    before = sim.contacts()
    assert len(before["i"]) > 500                    # a settled bed: many contacts
    path = tmp_path / "bed.chk"
    sim.checkpoint(path)
    a = hidem.Simulation.restart(path)
    after = a.contacts()
    order = np.lexsort((before["j"], before["i"]))
    order2 = np.lexsort((after["j"], after["i"]))
    assert np.array_equal(before["i"][order], after["i"][order2])
    assert np.array_equal(before["force"][order], after["force"][order2])
    b = hidem.Simulation.restart(path)
    a.run(steps=30, progress=False)
    b.run(steps=30, progress=False)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
