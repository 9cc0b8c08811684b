"""Restarts and mid-run changes lose nothing (issue 16).

* A restart continues bit for bit with either pair kernel, undivided and divided, in
  Python and in the program, on a collapsing frictional packing whose cards turn over
  between spatial sorts (the batched force phase sums in card-pool order, so the
  checkpoint carries the pool's layout).
* Appending particles after a run keeps every card with its history and the energy
  ledger; a material that would change the history layout after the start is refused.
* A no-op assignment of the positions changes neither the ledger nor the closure, and
  is accepted on a settled pile whose overlaps exceed ``initial_overlap``.
* ``contacts()`` reports the force the run applied, also with a fixed partner.
* A refused or failed call leaves the simulation as it was.
"""

from __future__ import annotations

import numpy as np
import pytest

import hidem
import hidem.checkpoint as hc
from hidem import scenes
from hidem.io.program import read_snapshot, run_program

# the collapse: 2000 spheres poured at random, sorted every 1000 steps; the checkpoint
# falls 137 steps after a sort, with cards freed and taken since then
N_PART, SORT, K_CK, K_END = 2000, 1000, 7137, 9000


def collapse(kernel: str, regions) -> hidem.Simulation:
    sim = scenes.dense_box(N_PART, settle=False, friction=0.5, regions=regions)
    sim.sort_every = SORT
    sim.kernel = kernel
    sim.dt = 0.2 * sim.critical_dt      # fixed: "auto" is resolved anew at each run()
    return sim


def state(sim: hidem.Simulation) -> dict:
    pairs, hist = sim.cards()
    return {"position": sim.positions, "velocity": sim.velocities,
            "angular_velocity": sim.angular_velocities, "pairs": pairs, "history": hist,
            "energies": np.array(list(sim.energies().values())), "step": sim.step}


def assert_same(got: dict, ref: dict, what: str) -> None:
    bad = {k: float(np.max(np.abs(np.asarray(got[k], float) - np.asarray(ref[k], float))))
           if np.shape(got[k]) == np.shape(ref[k]) else "shape"
           for k in ref if not np.array_equal(got[k], ref[k])}
    assert not bad, f"{what}: differs from the straight run: {bad}"


@pytest.fixture(scope="module", params=[("batched", 1), ("batched", (2, 2, 2)),
                                        ("scalar", 1), ("scalar", (2, 2, 2))],
                ids=["batched", "batched-regions222", "scalar", "scalar-regions222"])
def collapse_case(request, tmp_path_factory):
    kernel, regions = request.param
    tmp = tmp_path_factory.mktemp("collapse")
    ref = collapse(kernel, regions)
    dt = ref.dt
    ref.run(steps=K_END, progress=False)
    split = collapse(kernel, regions)
    split.dt = dt
    split.run(steps=K_CK - K_CK % SORT, progress=False)
    before = split.counts()
    split.run(steps=K_CK % SORT, progress=False)
    after = split.counts()
    split.checkpoint(tmp / "ck.bin")
    out = {"ref": state(ref), "ck": tmp / "ck.bin", "tmp": tmp, "kernel": kernel,
           "turnover": (after["cards_added"] - before["cards_added"],
                        after["cards_removed"] - before["cards_removed"])}
    ref.close()
    split.close()
    return out


def test_the_collapse_turns_cards_over_before_the_checkpoint(collapse_case):
    added, removed = collapse_case["turnover"]
    assert added > 0 and removed > 0


def test_restart_continues_bit_for_bit(collapse_case):
    with hidem.Simulation.restart(collapse_case["ck"]) as sim:
        assert sim.kernel == collapse_case["kernel"]
        sim.run(steps=K_END - K_CK, progress=False)
        assert_same(state(sim), collapse_case["ref"], f"{collapse_case['kernel']} restart")


def test_program_continues_a_python_checkpoint_bit_for_bit(collapse_case):
    nml = hc.write_restart_input(collapse_case["ck"], collapse_case["tmp"] / "prog",
                                 K_END - K_CK, prefix="snap")
    snap = read_snapshot(run_program(nml, timeout=300).final)
    ref = collapse_case["ref"]
    assert snap["step"] == K_END
    for k in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(snap[k], ref[k]), f"program: {k} differs"
    # the snapshot holds the ledger's first ten entries (the features' ones: checkpoint)
    se = np.array(list(snap["energies"].values()))
    assert np.array_equal(se, ref["energies"][:len(se)])


def test_checkpoint_carries_the_pool_layout(collapse_case):
    d = hc.read(collapse_case["ck"])
    pool = d["pool"]
    m = int(d["iset"][13])
    assert pool["slot"].shape == (m,)
    assert pool["slot"].size + pool["free"].size == pool["blocks"] * pool["block_size"]
    # the pool order has drifted from chain order since the sort (else nothing to carry)
    assert not np.all(np.diff(pool["slot"]) > 0)


# ---- contacts() reports what the force phase computes ------------------------------------

@pytest.mark.parametrize("kernel", ["batched", "scalar"])
def test_contacts_with_a_fixed_partner_equal_the_applied_force(kernel):
    """A sphere hitting a prescribed (fixed) sphere and a plane: m* is the free sphere's
    mass in the force phase; the report must use the same m* and kinematics. The force
    phase is re-evaluated at the reported state (a velocity assignment invalidates the
    forces, prepare() recomputes them without advancing the history), so the report and
    the applied force see the same positions and velocities: they agree to round-off
    (1e-12 relative; the batched kernel orders its operations differently). Before, the
    report's own m* gave 30 % less force on this impact."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
    sim.kernel = kernel
    sim.add_material(hidem.Material(young=5e6, poisson=0.3, density=2500.0,
                                    restitution=0.3, friction=0.5))
    sim.add_wall(hidem.Plane((0.0, 0.0, -0.01), (0.0, 0.0, 1.0)))
    sim.add_particles([[0.0, 0.0, 0.0], [0.0005, 0.0, 0.00201], [0.02, 0.0, -0.00880]],
                      1e-3, velocities=[[0, 0, 0], [0.0, 0.0, -0.3], [0.1, 0.0, -0.3]],
                      fixed=[True, False, False])
    seen = 0
    for _ in range(400):
        if seen >= 20:
            break
        sim.run(steps=2, progress=False)
        if len(sim.contacts()["force"]) == 0:
            continue
        sim.velocities = sim.velocities      # forces invalid: recomputed at this state
        sim.prepare()
        c = sim.contacts()
        f = sim.forces
        for i, j, fc in zip(c["i"], c["j"], c["force"]):
            # the pair (0, 1): force on 0 reported, on 1 applied; the wall: on particle 2
            applied = -f[1] if j == 1 else f[i]
            assert np.allclose(fc, applied, rtol=1e-12, atol=1e-12 * np.abs(applied).max()), \
                (i, j, fc, applied)
            seen += 1
    assert seen >= 20


# ---- appending particles and changing materials after a run -----------------------------

def pile(n=300, young=5e6, friction=0.5, steps=3000, seed=3) -> hidem.Simulation:
    """n spheres of 1 mm poured into a 12 mm box and run for ``steps`` steps."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
    k = sim.add_material(hidem.Material(young=young, poisson=0.3, density=2500.0,
                                        restitution=0.5, friction=friction))
    sim.add_walls(hidem.box((0.0, 0.0, 0.0), (0.012, 0.012, 0.06)))
    pos, r = hidem.packing.random_box(n, 1e-3, (0.0, 0.0, 0.0), (0.012, 0.012, 0.03),
                                      rng=seed)
    sim.add_particles(pos, r, material=k)
    sim.run(steps=steps, progress=False)
    return sim


def test_append_after_a_run_keeps_every_card_and_the_ledger():
    sim = pile()
    pairs0, hist0 = sim.cards()
    e0 = sim.energies()
    assert np.abs(hist0).max() > 0          # the pile holds tangential springs
    new = np.array([[0.003 + 0.0025 * i, 0.006, 0.05] for i in range(3)])
    idx = sim.add_particles(new, 1e-3, velocities=[[0.0, 0.0, -0.1]] * 3)
    assert list(idx) == [300, 301, 302]
    pairs1, hist1 = sim.cards()
    old = {tuple(p): h for p, h in zip(pairs0, hist0)}
    now = {tuple(p): h for p, h in zip(pairs1, hist1)}
    kept = [p for p in old if p in now]
    # a rebuild at the new state may drop far candidates (zero history); every card
    # with a history stays, bit for bit
    assert all(p in now for p in old if np.any(old[p] != 0))
    assert all(np.array_equal(old[p], now[p]) for p in kept)
    e1 = sim.energies()
    for key in ("damping", "friction", "boundary_work", "reference"):
        assert e1[key] == e0[key], key
    # the newcomers' energy (kinetic + potential) came in as external work
    m = sim.masses[300:]
    brought = np.sum(0.5 * m * 0.01 + m * 9.81 * 0.05)
    assert e1["external_work"] - e0["external_work"] == pytest.approx(brought, rel=1e-9)
    assert e1["closure_error"] == pytest.approx(e0["closure_error"],
                                                abs=1e-12 * abs(e0["reference"]) + 1e-15)
    sim.run(steps=2000, progress=False)
    e2 = sim.energies()
    flow = abs(e2["reference"]) + abs(e2["external_work"]) + e2["damping"] + e2["friction"]
    assert abs(e2["closure_error"]) < 1e-3 * flow


def test_append_is_refused_with_nothing_changed_on_overlap():
    sim = pile(steps=500)
    before = state(sim)
    p = sim.positions[0]
    with pytest.raises(ValueError, match="overlap"):
        sim.add_particles([p + [0.0, 0.0, 1e-4]], 1e-3)
    assert_same(state(sim), before, "after a refused append")
    assert sim.n == 300


def test_a_material_that_changes_the_history_layout_is_refused_mid_run():
    sim = pile(n=100, friction=0.0, steps=500)
    before = state(sim)
    with pytest.raises(hidem.HidemError, match="history values per contact card"):
        sim.add_material(hidem.Material(young=5e6, poisson=0.3, density=2500.0,
                                        restitution=0.5, friction=0.5))
    assert len(sim.materials) == 1
    assert_same(state(sim), before, "after a refused material")
    # one that needs no more history is taken
    sim.add_material(hidem.Material(young=1e7, poisson=0.3, density=2000.0,
                                    restitution=0.5, friction=0.0))
    assert len(sim.materials) == 2
    sim.run(steps=10, progress=False)


# ---- assigning positions mid-run ----------------------------------------------------------

def test_a_no_op_position_assignment_changes_nothing():
    """A soft settled pile overlaps by more than initial_overlap (0.01 of the radius):
    assigning the present positions is accepted, and ledger and closure stay bit for bit."""
    sim = pile(young=2e5, steps=20000)
    pairs, _ = sim.cards()
    worst = max(0.0, *(1.0 - np.linalg.norm(sim.positions[i] - sim.positions[j]) / 2e-3
                       for i, j in pairs if j >= 0))
    assert worst > 2 * 0.01      # the overlaps the old check refused
    e0 = sim.energies()
    before = state(sim)
    sim.positions = sim.positions
    assert sim.energies() == e0
    after = state(sim)
    # the candidates are rebuilt at once (far cards may come or go); every card with a
    # history keeps it bit for bit
    springs = {tuple(p): h for p, h in zip(after["pairs"], after["history"])}
    assert all(np.array_equal(springs.get(tuple(p)), h)
               for p, h in zip(before["pairs"], before["history"]) if np.any(h != 0))
    for key in ("pairs", "history"):
        del before[key], after[key]
    assert_same(after, before, "after a no-op position assignment")


def test_moving_a_particle_books_its_energy_as_external_work():
    sim = pile(steps=3000)
    e0 = sim.energies()
    pos = sim.positions
    top = int(np.argmax(pos[:, 2]))
    pos[top, 2] += 0.005
    sim.positions = pos
    e1 = sim.energies()
    # the lift's potential energy, and the elastic energy its contacts held, came in
    assert e1["closure_error"] == pytest.approx(e0["closure_error"],
                                                abs=1e-9 * abs(e0["reference"]))
    assert e1["external_work"] - e0["external_work"] == pytest.approx(
        sim.masses[top] * 9.81 * 0.005 + (e1["elastic"] - e0["elastic"]), rel=1e-6)
    # a moved particle is checked against the run-time guard
    pos[top] = pos[(top + 1) % sim.n] + [0.0, 0.0, 1e-5]
    with pytest.raises(ValueError, match="max_overlap"):
        sim.positions = pos


# ---- failure paths leave the state as it was ------------------------------------------------

OOM_SCRIPT = r"""
import resource, sys
import numpy as np
import hidem
from hidem import _core
from hidem.errors import call_core
sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0.0, 0.0, -9.81))
sim.add_material(hidem.Material(young=5e6, poisson=0.3, density=2500.0, restitution=0.5,
                                friction=0.5))
sim.add_walls(hidem.box((0.0, 0.0, 0.0), (0.01, 0.01, 0.01)))
g = np.arange(3) * 0.003 + 0.002
pos = np.array([[x, y, z] for x in g for y in g for z in g])
sim.add_particles(pos, 1e-3)
sim.run(steps=200, progress=False)
before = (sim.positions, sim.velocities, sim.cards()[1], sim.energies())
m = 3_000_000                      # ~ 600 MB of particle arrays in the core
new = np.random.default_rng(1).uniform(0.02, 5.0, (m, 3))
z = np.zeros((m, 3)); r = np.full(m, 1e-3); ones = np.ones(m, np.int32)
soft, hard = resource.getrlimit(resource.RLIMIT_AS)
used = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
resource.setrlimit(resource.RLIMIT_AS, (used + 450 * 2**20, hard))
try:
    sim.add_particles(new, 1e-3)
    print("ACCEPTED")
except hidem.HidemError as e:
    print("REFUSED", e)
# the contract's replace-all call, under the same cap (its arrays made before it)
try:
    call_core(_core.hd_set_particles, sim.handle, new.T, z.T, z.T, r, ones, 0 * ones, ones)
    print("SET ACCEPTED")
except hidem.HidemError as e:
    print("SET REFUSED", e)
resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
after = (sim.positions, sim.velocities, sim.cards()[1], sim.energies())
same = all(np.array_equal(a, b) for a, b in zip(before[:3], after[:3])) and before[3] == after[3]
print("N", sim.n, "SAME", same)
sim.run(steps=10, progress=False)
print("RAN", sim.step)
"""


def test_out_of_memory_in_add_particles_leaves_the_particles(tmp_path):
    """An append, and the contract's replace-all call, that cannot get their memory (the
    address space capped just above what the process holds) are refused for memory; the
    27 particles, their cards and the ledger are as they were, and the run goes on.
    Before, the replace-all call freed the old arrays first: n went to 0."""
    import subprocess
    import sys
    script = tmp_path / "oom.py"
    script.write_text(OOM_SCRIPT)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "REFUSED cannot allocate" in out, out
    assert "SET REFUSED cannot allocate" in out, out
    assert "N 27 SAME True" in out, out
    assert "RAN 210" in out, out


@pytest.mark.parametrize("kernel", ["batched", "scalar"])
def test_program_runs_the_kernel_it_is_given(kernel, tmp_path):
    """write_program_input carries Simulation.kernel (namelist key kernel): the program
    and the Python layer give the same bits with either kernel, and the two kernels
    differ in the last bits (so the key is not ignored)."""
    from hidem.io.program import write_program_input
    runs = {}
    for k in ("batched", "scalar"):
        sim = collapse(k, 1)
        sim.dt = 2e-6
        if k == kernel:
            nml = write_program_input(sim, tmp_path / "p", steps=1500)
        sim.run(steps=1500, progress=False)
        runs[k] = sim.angular_velocities
        sim.close()
    snap = read_snapshot(run_program(nml, timeout=300).final)
    assert np.array_equal(snap["angular_velocity"], runs[kernel])
    assert not np.array_equal(runs["batched"], runs["scalar"])
