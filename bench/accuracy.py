#!/usr/bin/env python
"""Work-precision of hidem: error against run time for each contact law on four
reference problems (binary impact, sliding-to-rolling, solitary wave in a Hertz chain,
a settling packing), the measured stability limits, and the cost of the energy guard.

    .venv/bin/python bench/accuracy.py --quick          # a few minutes, into ./
    .venv/bin/python bench/accuracy.py --guard-cost 10000   # the full sweep (docs/)

The same as ``hidem accuracy``; the problems, measures and references are described in
hidem/accuracy.py. Writes the repository's docs/work_precision.csv, .md and .png
(``--out`` to change the folder; ``hidem accuracy`` writes into ./work_precision, with
--quick into the current directory); the last line printed is one JSON object: per
problem, law and measure the fitted convergence order and the dt at which the error
crosses 1e-3. One thread (bench/_common.py).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (first: one thread before numpy/hidem load)

from hidem.accuracy import main  # noqa: E402

if __name__ == "__main__":
    docs = Path(__file__).resolve().parents[1] / "docs"
    sys.exit(main(["--out", str(docs)] + sys.argv[1:]))   # a later --out wins
