"""Smoke test of the side-by-side benchmark bench/peers.py (hidem, LIGGGHTS, LAMMPS).

Optional: skipped, with the reason, when the peer executables (Debian's ``liggghts`` and
``lammps`` packages) are not installed; it never installs them. A flowing scene of 500
spheres for 1500 steps in the three codes, about 15 s in all: the JSON line has each code's
figures and the hidem/peer ratios, and hidem's kinetic-energy history and packing fraction
agree with both peers within the benchmark's tolerances. Also the pure-numpy contact
analysis of peers_lib against brute force (no peers needed).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))
import peers_lib  # noqa: E402


def _missing_peers() -> list:
    found = peers_lib.find_peers()
    return [c for c in ("liggghts", "lammps") if not found[c]]


def test_contact_stats_against_brute_force():
    rng = np.random.default_rng(5)
    pos = rng.uniform(0.0, 0.02, (600, 3))
    r = rng.uniform(0.8e-3, 1.2e-3, 600)
    box = ((0.0, 0.02), (0.0, 0.02), (0.0, 0.02))
    cs = peers_lib.contact_stats(pos, r, box)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    iu = np.triu_indices(len(pos), 1)
    ov = (r[:, None] + r[None])[iu] - d[iu]
    walls = sum(int(np.sum(pos[:, k] - r < 0) + np.sum(pos[:, k] + r > 0.02)) for k in range(3))
    assert cs["pair_contacts"] == int(np.sum(ov > 0))
    assert cs["wall_contacts"] == walls
    assert cs["mean_overlap_over_r"] == pytest.approx(ov[ov > 0].mean() / r.mean(), rel=1e-12)
    assert cs["contacts_per_particle"] == pytest.approx((2 * np.sum(ov > 0) + walls) / 600)


@pytest.mark.skipif(bool(_missing_peers()),
                    reason="peer codes not installed: " + ", ".join(_missing_peers())
                    + " (apt-get install -y liggghts lammps; bench/peers/README.md)")
def test_peers_smoke(tmp_path):
    cmd = [sys.executable, str(BENCH / "peers.py"), "--scene", "flow", "--n", "500",
           "--steps", "1500", "--no-install", "--quiet", "--out", str(tmp_path)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env,
                       cwd=str(tmp_path))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(out["codes"]) == {"hidem", "liggghts", "lammps"}, out.get("missing")
    for code, v in out["codes"].items():
        assert v["cundall_number"] > 0 and v["peak_rss_bytes"] > 0, code
        assert v["bytes_per_particle"] == pytest.approx(v["peak_rss_bytes"] / 500)
    for peer in ("liggghts", "lammps"):
        ratio = out["ratios"][f"hidem/{peer}"]
        for key in ("cundall_number", "peak_rss_bytes", "bytes_per_particle"):
            assert ratio[key] == pytest.approx(out["codes"]["hidem"][key] / out["codes"][peer][key])
    # the physics agrees: KE history within the tolerances of the peak, packing fraction
    assert out["agreement"]["hidem_agrees"], out["physics"]["pairs"]
    pairs = out["physics"]["pairs"]
    assert pairs["hidem-liggghts"]["ke_samples"] == 101
    assert out["hidem_build"]["commit"]
