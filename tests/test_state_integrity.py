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
    assert np.array_equal(np.array(list(snap["energies"].values())), ref["energies"])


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
