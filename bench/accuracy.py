#!/usr/bin/env python
"""Work-precision of hidem: time-step error against run time for each contact law and
integration scheme on three deterministic problems (binary impact, sliding-to-rolling,
solitary wave in a Hertz chain; errors against the converged discrete solution, the gap
to theory apart) and settling ensembles over 5 seeds (statistical observables against
their seed spread), the x-axis the run time of a 10^5-sphere dense packing at that step;
the measured stability limits, and the cost of the energy guard.

    .venv/bin/python bench/accuracy.py --quick          # about a minute of CPU, into ./
    .venv/bin/python bench/accuracy.py --no-thresholds  # the full sweep (docs/)

The same as ``hidem accuracy``; the problems, measures and references are described in
hidem/accuracy.py. Writes the repository's docs/work_precision.csv, .md and .png
(``--out`` to change the folder; ``hidem accuracy`` writes into ./work_precision, with
--quick into the current directory); the last line printed is one JSON object: per
problem, law, scheme and measure the fitted convergence order and the dt at which the
error crosses 1e-3, per ensemble observable the dt where its dt-error rises above the
seed spread, and the one-line reading. One thread (bench/_common.py).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402,F401  (first: one thread before numpy/hidem load)

from hidem.accuracy import main  # noqa: E402

if __name__ == "__main__":
    docs = Path(__file__).resolve().parents[1] / "docs"
    sys.exit(main(["--out", str(docs)] + sys.argv[1:]))   # a later --out wins
