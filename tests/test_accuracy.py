"""The work-precision problems of hidem.accuracy: their theory, their measured errors at
fine and coarse steps, the convergence order of velocity Verlet, the stability criterion
of the bisection, the outputs and the ``hidem accuracy`` command.

Expected values come from formulas (sources in hidem/accuracy.py); tolerances are
justified next to each assertion from the order of the scheme (second order for the
elastic force, first order for the dashpot, hidem_integrator.f90) or from the model's own
floor (the lever arm r - delta of the slider, the long-wave approximation of the chain).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import hidem
from hidem import accuracy as A


# ---------------------------------------------------------------------------------------
# theory
# ---------------------------------------------------------------------------------------

def test_nesterenko_speed_is_the_long_wave_soliton():
    """V_s = (4/5)^(2/5) c^(4/5) v_m^(1/5) satisfies Nesterenko's V_s = (2/sqrt 5) c
    xi_m^(1/4) with the strain xi_m = v_m / V_s of a travelling wave, and c^2 = 2 E /
    (pi rho (1 - nu^2)) is A (2a)^(5/2) / m for the Hertz law of the core between two
    spheres of radius a (A = 4/3 E* sqrt(R*), E* = E / (2 (1 - nu^2)), R* = a / 2), so
    the speed does not depend on the radius."""
    E, nu, rho, vm = 5e7, 0.25, 2650.0, 0.7
    V = A.nesterenko_speed(vm, E, nu, rho)
    c = math.sqrt(2 * E / (math.pi * rho * (1 - nu ** 2)))
    assert V == pytest.approx(2 / math.sqrt(5) * c * (vm / V) ** 0.25, rel=1e-12)
    for a in (1e-4, 1e-3, 1e-2):
        force_coeff = 4 / 3 * E / (2 * (1 - nu ** 2)) * math.sqrt(a / 2)
        m = 4 / 3 * math.pi * a ** 3 * rho
        assert force_coeff * (2 * a) ** 2.5 / m == pytest.approx(c * c, rel=1e-12)
    # V ~ v_m^(1/5)
    assert A.nesterenko_speed(32 * vm, E, nu, rho) == pytest.approx(2 * V, rel=1e-12)


def test_hertz_theory_constants():
    """t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5) (Johnson 1985, 11.24) and
    F_max = 4/3 E* sqrt(R*) delta_max^(3/2)."""
    m, R, E, v = 1e-5, 5e-4, 3e7, 1.3
    th = A.hertz_theory(m, R, E, v)
    assert th["duration"] == pytest.approx(2.868 * (m * m / (R * E * E * v)) ** 0.2,
                                           rel=2e-4)
    assert th["force_max"] == pytest.approx(4 / 3 * E * math.sqrt(R)
                                            * th["delta_max"] ** 1.5, rel=1e-12)
    lin = A.linear_theory(m, 1e4, 1.0, v)
    assert lin["duration"] == pytest.approx(math.pi * math.sqrt(m / 1e4), rel=1e-12)


# ---------------------------------------------------------------------------------------
# the problems
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_impact_converges_at_second_order(law):
    """The contact duration of the elastic impact (zero crossings of the overlap,
    interpolated) is second order in dt (velocity Verlet): from 0.2 to 0.5 of the
    critical step its error grows by 2.5^2 = 6.25 (asserted between 3.5 and 11, i.e. an
    order between 1.4 and 2.6: where the contact starts between two steps adds a
    fluctuating part, which is also why finer steps are not compared). At 0.02 the
    duration and the sampled maximum force are within 1e-4 of theory; the restitution
    (dashpot on the half-step velocity, first order) within 2e-3."""
    r1, r2, r3 = (A.impact(law, f, repeats=1) for f in (0.5, 0.2, 0.02))
    for r in (r1, r2, r3):
        assert r["status"] == "ok"
    ratio = r1["errors"]["duration"] / r2["errors"]["duration"]
    assert 3.5 < ratio < 11.0, (r1["errors"], r2["errors"])
    assert r3["errors"]["duration"] < 1e-4 and r3["errors"]["force_max"] < 1e-4
    assert r3["errors"]["restitution"] < 2e-3
    assert r3["closure"] < 5e-3
    assert r3["seconds"] > 0 and r3["steps"] > r1["steps"]


def test_impact_fails_loudly_far_above_the_estimate():
    """At 8x the critical step the impact is stopped by the guard (status "guard", its
    message kept), not reported as a result."""
    r = A.impact("hertz", 8.0, repeats=1)
    assert r["status"] == "guard"
    assert "reduce dt" in r["message"]
    assert r["errors"] == {}


@pytest.mark.parametrize("law", ["hertz", "linear"])
def test_slide_to_roll(law):
    """The 5/7 law: while sliding, the forces are constant (gravity, the normal force at
    rest, Coulomb friction mu m g), which velocity Verlet integrates exactly; the error
    is the model's floor, the lever arm r - delta of the contact force (delta / r =
    1.3e-4 Hertz, 1.1e-5 linear), and the same at any step (to 1e-6)."""
    m = 4 / 3 * math.pi * A.RADIUS ** 3 * A.MATERIAL.density
    if law == "hertz":
        es = A.MATERIAL.young / (1 - A.MATERIAL.poisson ** 2)
        delta = (m * A.G / (4 / 3 * es * math.sqrt(A.RADIUS))) ** (2 / 3)
    else:
        delta = m * A.G / A.MATERIAL.kn
    fine, coarse = A.slide(law, 0.1, repeats=1), A.slide(law, 1.0, repeats=1)
    for r in (fine, coarse):
        assert r["status"] == "ok"
        for e in r["errors"].values():
            assert e < 2 * delta / A.RADIUS
    for k in fine["errors"]:
        assert abs(fine["errors"][k] - coarse["errors"][k]) < 1e-6


def test_chain_solitary_wave_speed():
    """The solitary wave of the struck Hertz chain travels at Nesterenko's speed for its
    amplitude within 1.5 % (the long-wave theory is ~0.8 % off the discrete chain, the
    floor of this error), its peak particle velocity is below the striker's 1 m/s, and
    the wave keeps its speed on halving the step (within 0.1 %)."""
    r1, r2 = A.chain("hertz", 0.1, repeats=1), A.chain("hertz", 0.05, repeats=1)
    for r in (r1, r2):
        assert r["status"] == "ok"
        assert r["errors"]["wave_speed"] < 0.015
        assert 0.3 < r["peak_velocity"] < 1.0
    assert r1["wave_speed"] == pytest.approx(r2["wave_speed"], rel=1e-3)
    with pytest.raises(ValueError, match="Hertz law only"):
        A.chain("linear", 0.1)


def test_settle_against_its_reference(monkeypatch):
    """A short settling run (100 spheres, 5 ms) against the run at 1/16 of the auto step:
    finite errors, a kinetic-energy history within 10 % of the reference's maximum at
    the auto step, and a ledger that closes to 2 % of the potential energy released."""
    monkeypatch.setattr(A, "SETTLE_TIME", 0.005)
    monkeypatch.setattr(A, "_SETTLE_REF", {})
    r = A.settle("hertz", hidem.AUTO_DT_FRACTION, n=100)
    assert r["status"] == "ok"
    assert r["errors"]["ke_history"] < 0.1
    assert np.isfinite(r["errors"]["positions"])
    assert r["closure"] < 0.02


# ---------------------------------------------------------------------------------------
# the stability criterion of the bisection
# ---------------------------------------------------------------------------------------

def _sphere_at_rest(law="linear"):
    mat = A._mat(restitution=1.0, friction=0.5)
    m = 4 / 3 * math.pi * A.RADIUS ** 3 * mat.density
    d = m * A.G / mat.kn
    s = hidem.Simulation(law=law, dt=1.0, gravity=(0, 0, -A.G))
    k = s.add_material(mat)
    s.add_wall(hidem.Plane((0, 0, 0), (0, 0, 1)))
    s.add_particles([[0, 0, A.RADIUS - d]], A.RADIUS, material=k, velocities=[[1e-4, 0, 0]])
    return s


def test_persistent_criterion_finds_the_verlet_limit():
    """A sphere resting on a plane with a linear spring and no damping is an oscillator
    omega = sqrt(kn / m) (the tangential mode has the same omega for kt = 2/7 kn: 3.5 kt
    / m); velocity Verlet is stable for omega dt < 2, i.e. dt < 2 sqrt(m / kn) = 4x the
    estimate (1/2 sqrt(m / kn) for e = 1). The criterion (energy created beyond 1 % of
    the scale) says stable at 2x, unstable at 4.3x, and bisects to a limit between 2.5x
    and 4x: close to the limit a stable Verlet oscillator's energy error grows like
    (omega dt)^2 / (4 - (omega dt)^2), so the 1 % criterion flags it a little early."""
    assert A._persistent_stable(_sphere_at_rest, 2.0, 1500)
    assert not A._persistent_stable(_sphere_at_rest, 4.3, 1500)
    lo, hi = A._bisect(lambda f: A._persistent_stable(_sphere_at_rest, f, 1500), 1.0,
                       16.0, steps=6)
    assert 2.5 < lo <= 4.0 and lo < hi < 4.5


# ---------------------------------------------------------------------------------------
# outputs and the command line
# ---------------------------------------------------------------------------------------

def test_sweep_and_outputs(tmp_path):
    """A tiny sweep (impact, two steps and one beyond the estimate that fails) writes the
    CSV (one row per measure), the markdown (scheme named, auto step marked, the failure
    reported) and the PNG."""
    rows = A.sweep(problems=("impact",), laws=("hertz",), fractions=(0.05, 0.2),
                   beyond=(8.0, 16.0))
    assert [r["fraction"] for r in rows] == [0.05, 0.2, 8.0]       # stops at the failure
    assert rows[-1]["status"] == "guard"
    thr = [{"scene": "s", "law": "hertz", "restitution": 0.5, "friction": 0.5, "lo": 1.2,
            "hi": 1.3, "note": ""}]
    paths = A.write_outputs(rows, tmp_path, thresholds=thr,
                            guard={"n": 10, "steps": 5, "seconds_on": 1.01,
                                   "seconds_off": 1.0, "cost": 0.01})
    with open(paths["csv"]) as f:
        got = list(csv.DictReader(f))
    ok = [g for g in got if g["status"] == "ok"]
    assert {g["measure"] for g in ok} == {"restitution", "force_max", "duration"}
    assert len(ok) == 6 and all(g["scheme"] == "velocity Verlet" for g in ok)
    md = paths["md"].read_text()
    assert "velocity Verlet" in md and "0.2 (auto)" in md and "guard" in md
    assert "+1.0 %" in md and "| s | hertz |" in md
    assert paths["png"].stat().st_size > 10000


def test_cli_registers_accuracy():
    """``hidem accuracy`` is registered through register_cli and parses its options."""
    from hidem import cli
    parser = cli.build_parser()
    args = parser.parse_args(["accuracy", "--quick", "--problems", "impact", "--laws",
                              "linear", "--no-thresholds", "--out", "x"])
    assert args.quick and args.problems == ["impact"] and args.laws == ["linear"]
    assert args._run is A.run_cli
    # by default it writes into ./work_precision, with --quick into the current folder,
    # never into a docs/ folder of the cwd
    assert A.output_folder(parser.parse_args(["accuracy"])) == Path("work_precision")
    assert A.output_folder(parser.parse_args(["accuracy", "--quick"])) == Path(".")


# ---------------------------------------------------------------------------------------
# the summary line: convergence order and the step at an error level
# ---------------------------------------------------------------------------------------

def test_summary_fits_the_order_and_the_crossing():
    """Synthetic sweep rows with error = 0.05 (dt / dtc)^2: the fitted order is 2 and
    the error crosses 1e-3 at dt / dtc = sqrt(1e-3 / 0.05) = 0.1414 (exact for a power
    law, which the log-log interpolation is); failed runs and steps beyond the critical
    one are left out of the fit; a measure that never reaches 1e-3 has no crossing."""
    dtc = 1e-5
    rows = [{"problem": "p", "law": "hertz", "fraction": f, "dt": f * dtc, "status": "ok",
             "errors": {"a": 0.05 * f * f, "b": 1e-6 * f}}
            for f in (0.02, 0.05, 0.2, 0.5)]
    rows.append({"problem": "p", "law": "hertz", "fraction": 2.0, "dt": 2.0 * dtc,
                 "status": "ok", "errors": {"a": 1.0, "b": 1.0}})
    rows.append({"problem": "p", "law": "hertz", "fraction": 4.0, "dt": 4.0 * dtc,
                 "status": "guard", "errors": {"a": 9.0, "b": 9.0}})
    s = A.summary(rows)
    a = s["problems"]["p"]["hertz"]["a"]
    assert a["order"] == pytest.approx(2.0, rel=1e-12)
    assert a["fraction_at_level"] == pytest.approx(math.sqrt(1e-3 / 0.05), rel=1e-12)
    assert a["dt_at_level"] == pytest.approx(math.sqrt(1e-3 / 0.05) * dtc, rel=1e-12)
    assert a["points"] == 4
    b = s["problems"]["p"]["hertz"]["b"]
    assert b["order"] == pytest.approx(1.0, rel=1e-12)
    assert b["dt_at_level"] is None
    assert s["scheme"] == A.SCHEME and s["level"] == 1e-3


def test_quick_report_goes_into_the_current_directory(tmp_path, monkeypatch, capsys):
    """``hidem accuracy --quick`` writes work_precision.* into the current directory (not
    ./docs), and its last line is one JSON object with the impact problem's fitted
    orders (the Hertz impact's force maximum and duration converge at order ~2)."""
    monkeypatch.chdir(tmp_path)
    assert A.main(["--quick", "--problems", "impact", "--laws", "hertz",
                   "--no-thresholds"]) == 0
    for ext in ("csv", "md", "png"):
        assert (tmp_path / f"work_precision.{ext}").is_file()
    assert not (tmp_path / "docs").exists()
    last = capsys.readouterr().out.strip().splitlines()[-1]
    s = json.loads(last)
    imp = s["problems"]["impact"]["hertz"]
    assert set(imp) == {"restitution", "force_max", "duration"}
    assert 1.5 < imp["duration"]["order"] < 2.5
