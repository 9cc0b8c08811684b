"""The README's code blocks, run exactly as written, in order, from a fresh folder.

A ```python block runs as a script of its own (``python -c``); a block without a
language runs in one bash shell (``set -e``: every line must succeed) with the installed
``hidem`` and ``hidem-run`` on the PATH. A ```console block is not run: it holds commands
that cannot run inside the test suite (``make test`` itself).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
_FENCE = re.compile(r"^```([\w-]*)\s*\n(.*?)^```\s*$", re.S | re.M)


def blocks() -> list:
    """(language, text, line) of each fenced block of the README."""
    text = README.read_text()
    return [(m.group(1), m.group(2), text.count("\n", 0, m.start()) + 1)
            for m in _FENCE.finditer(text)]


def test_readme_blocks_are_known():
    """Every block is python, shell (no language) or console (not run); a new language
    would be silently skipped."""
    langs = [b[0] for b in blocks()]
    assert set(langs) <= {"python", "", "console"}, langs
    assert langs.count("python") >= 3 and langs.count("") >= 1


def test_readme_runs_as_written(tmp_path):
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    ran = []
    for lang, text, line in blocks():
        if lang == "console":
            continue
        cmd = [sys.executable, "-c", text] if lang == "python" else \
            ["bash", "-e", "-c", text]
        r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, (f"README.md line {line}: the block failed\n{text}\n"
                                   f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        ran.append((line, r))
    # what the blocks say they make
    for p in ("out/pour.h5", "out/pour.xmf", "run1/run.nml", "run1/run.h5", "run1/run.xmf",
              "run1/last.png"):
        assert (tmp_path / p).is_file(), p
    # the steering block (the second) stops the drum just after one radian
    angle = float(ran[1][1].stdout.split()[-1])
    assert 1.0 <= angle < 1.1, angle
    from hidem.io import read_trajectory
    assert read_trajectory(tmp_path / "run1" / "run.h5")["frames"] == 5
