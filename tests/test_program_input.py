"""The standalone program refuses what the Python reader refuses (issue 17), by one table
of rules (hidem.io.namelist.RULES) in the same words: each rule is broken once and both
the real ``hidem-run`` and ``read_program_input`` must refuse it naming the group, the key,
the value and the rule; the program exits 1 without gfortran's STOP text and writes
nothing. Then the command line, typos in keys, type errors and a lying particle file.
"""

import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import hidem
import hidem.sources
from hidem.io import program
from hidem.io.namelist import MAX_REGIONS, RULES, SCHEMA, NamelistError, _words


def _scene_input(folder: Path) -> Path:
    """A small scene's program input (polygon walls, so that &wall has vertices)."""
    sim = hidem.Simulation(law="hertz", dt="auto", gravity=(0, 0, -9.81))
    sim.add_material(hidem.GLASS)
    sim.add_walls(hidem.box((0, 0, 0), (0.02, 0.02, 0.02), kind="polygon"))
    pos, r = hidem.packing.random_box(20, 1e-3, (0, 0, 0), (0.02, 0.02, 0.02), rng=0)
    sim.add_particles(pos, r)
    # a driven region (issue 20), so that &driven's rules are broken too
    sim.add_driven_region(hidem.sources.Box((0, 0, 0), (0.02, 0.02, 0.005)),
                          velocity=(0.0, 0.0, 0.01))
    # a source and a sink recycling into it, so that &source's and &sink's are too
    src = sim.add_source(hidem.sources.Box((0, 0, 0.014), (0.02, 0.02, 0.02)), rate=1e-4,
                         radius=("lognormal", 1e-3, 0.1), seed=1)
    sim.add_sink(hidem.sources.Box((0, 0, 0.006), (0.02, 0.02, 0.008)), recycle_to=src)
    nml = program.write_program_input(sim, folder, steps=20, output_every=10,
                                      checkpoint_every=10)
    sim.close()
    return nml


def _override(nml: Path, group: str, text: str) -> None:
    """Add ``text`` (assignments) at the end of the first &group (the last value of a
    key wins, for the program as for the Python reader). An optional group the scene
    has not (&periodic) is added empty first."""
    src = nml.read_text()
    if group not in ("run", "material", "wall") and \
            not re.search(rf"^&{group}\b", src, flags=re.M):
        src += f"&{group}\n/\n"
    m = re.search(rf"^&{group}\b.*?^/", src, flags=re.M | re.S)
    assert m, group
    nml.write_text(src[:m.end() - 1] + text + "\n" + src[m.end() - 1:])


def _violations():
    """(id, group, assignment text, expected words) breaking each rule once, and every
    real one with NaN."""
    out = []
    for g, rules in RULES.items():
        for key, rule in rules.items():
            typ, shape, _ = SCHEMA[g][key]
            words = _words(rule)
            lhs = f"{key}(1, 1)" if key == "vertices" else (f"{key}(1)" if shape else key)
            if "choices" in rule:
                out.append((f"{g}-{key}-unknown", g, f"  {key} = 'bogus'", words))
                continue
            if typ == "f":
                out.append((f"{g}-{key}-nan", g, f"  {lhs} = NaN", words))
            lo, hi = rule.get("lo"), rule.get("hi")
            if lo is not None:
                v = (lo if rule.get("lo_open") else lo - 1) if typ == "f" else lo - 1
                out.append((f"{g}-{key}-below", g, f"  {lhs} = {v!r}", words))
            if hi is not None:
                v = (hi if rule.get("hi_open") else hi + 1) if typ == "f" else hi + 1
                out.append((f"{g}-{key}-above", g, f"  {lhs} = {v!r}", words))
    out.append(("run-initial-above-max", "run", "  initial_overlap = 0.9, max_overlap = 0.5",
                "must be <= max_overlap"))
    out.append(("run-regions-overflow", "run", "  regions = 100000, 100000, 100000",
                f"makes 1000000000000000 regions, must be <= {MAX_REGIONS:g}"))
    return out


#: (id, group, text, words): also the program's part of bench/bad_input.py's catalogue
CASES = _violations()


def _run(args, cwd, timeout=60):
    return subprocess.run([str(program.program_path()), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _outputs(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith("snap") or p.name.startswith("checkpoint"))


def attempt(case, tmp: Path) -> dict:
    """Break one rule: what the program and the Python reader say. Used by the test and
    by bench/bad_input.py."""
    name, group, text, words = case
    nml = _scene_input(tmp)
    _override(nml, group, text)
    key = text.split("=")[0].strip().split("(")[0]
    head = f"&{group}: {key} = "
    r = _run([nml.name], tmp)
    try:
        program.read_program_input(nml)
        py = None
    except NamelistError as e:
        py = str(e)
    clear = r.returncode == 1 and head in r.stderr and words in r.stderr \
        and "STOP" not in r.stderr and py is not None and head in py and words in py
    return {"case": name, "raised": f"exit {r.returncode}", "message": r.stderr.strip(),
            "python": py, "clear": clear, "unchanged": _outputs(tmp) == [],
            "refused": r.returncode in (1, 2)}


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_program_and_python_refuse_by_the_same_rule(case, tmp_path):
    r = attempt(case, tmp_path)
    assert r["raised"] == "exit 1", r
    assert r["clear"], r
    assert r["unchanged"], _outputs(tmp_path)


def test_the_rules_cover_every_bounded_key_and_the_good_input_runs(tmp_path):
    """Every key in RULES exists in SCHEMA, and the unmodified input runs (exit 0)."""
    for g, rules in RULES.items():
        assert set(rules) <= set(SCHEMA[g]), g
    nml = _scene_input(tmp_path)
    program.read_program_input(nml)
    r = _run([nml.name], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "snap_final.bin" in _outputs(tmp_path)


@pytest.mark.parametrize("group,typo", [("run", "nstep = 10"), ("material", "yung = 1e7"),
                                        ("wall", "knd = 'plane'")])
def test_a_typo_in_a_key_lists_the_valid_keys(tmp_path, group, typo):
    nml = _scene_input(tmp_path)
    _override(nml, group, "  " + typo)
    r = _run([nml.name], tmp_path)
    assert r.returncode == 1 and "STOP" not in r.stderr, r.stderr
    name = typo.split()[0]
    assert f"&{group}: {name} is not a key of &{group} (in run.nml)" in r.stderr, r.stderr
    listed = r.stderr.split("its keys are: ")[1].strip()
    assert listed.split(", ") == list(SCHEMA[group]), listed
    with pytest.raises(NamelistError, match=rf"&{group}: .* is not a variable of the group"):
        program.read_program_input(nml)


@pytest.mark.parametrize("group,text,words", [
    ("run", "nsteps = fast", "nsteps = fast must be an integer"),
    ("run", "dt = 'small'", "dt = 'small' must be a real number"),
    ("run", "check_dt = maybe", "check_dt = maybe must be a logical (.true./.false.)"),
    ("material", "young = 5e7, poisson = 1e", "poisson = 1e must be a real number"),
    ("wall", "nv = 4.5", "nv = 4.5 must be an integer"),
])
def test_a_type_error_names_the_group_the_key_and_the_rule(tmp_path, group, text, words):
    """Not gfortran's words ("Bad integer for item 1 in list input"): the assignment
    at fault, found by reading each one of the group again on its own."""
    nml = _scene_input(tmp_path)
    _override(nml, group, "  " + text)
    r = _run([nml.name], tmp_path)
    assert r.returncode == 1 and "STOP" not in r.stderr, r.stderr
    assert f"&{group}: {words} (in run.nml)" in r.stderr, r.stderr
    assert _outputs(tmp_path) == []
    with pytest.raises(NamelistError, match=rf"&{group}: "):
        program.read_program_input(nml)


def test_help_and_usage(tmp_path):
    r = _run(["--help"], tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("usage: hidem-run input.nml"), r
    assert "cannot open" not in r.stdout + r.stderr
    for args in ([], ["a.nml", "b.nml"], ["--fast"]):
        r = _run(args, tmp_path)
        assert r.returncode == 2 and r.stderr.startswith("usage: hidem-run"), (args, r)
        assert "STOP" not in r.stderr
    r = _run(["missing.nml"], tmp_path)
    assert r.returncode == 1 and "cannot open the input missing.nml" in r.stderr, r.stderr
    assert "STOP" not in r.stderr


def test_a_particle_file_whose_header_lies_is_refused_before_allocating(tmp_path):
    """A header claiming 3e8 particles (28 GB) in a 2.5 kB file: refused as truncated at
    once (no allocation of 3e8 particles is tried)."""
    nml = _scene_input(tmp_path)
    pf = tmp_path / "particles.bin"
    data = bytearray(pf.read_bytes())
    data[8:12] = np.int32(300_000_000).tobytes()
    pf.write_bytes(bytes(data))
    r = _run([nml.name], tmp_path, timeout=30)
    assert r.returncode == 1, r
    assert "is truncated: the header says 300000000 particles" in r.stderr, r.stderr
    assert _outputs(tmp_path) == []


@pytest.mark.parametrize("group,text,bad", [
    ("periodic", "axes = .true., .true., .false.\n  box_lo = 'x', 0, 0", "box_lo"),
    # gfortran ends this read as at the end of the file: the group was silently ignored
    ("periodic", "axes = .true., .true., .false.\n  shear_rate = 'fast'", "shear_rate")])
def test_a_bad_value_in_an_optional_group_is_named_by_its_own_reader(tmp_path, group, text,
                                                                     bad):
    """A mistyped value in &periodic (or &bonds) is found by reading that group's keys
    one by one, not with &wall's reader, which refused every key of theirs, the valid
    first one included (it named axes)."""
    nml = _scene_input(tmp_path)
    with open(nml, "a") as f:
        f.write(f"\n&{group}\n  {text}\n/\n")
    r = _run([nml.name], tmp_path)
    assert r.returncode == 1 and "STOP" not in r.stderr, r.stderr
    assert f"&{group}: {bad} = " in r.stderr, r.stderr
