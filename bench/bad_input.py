"""Run the catalogue of bad inputs (tests/test_bad_input.py, and the program's namelist
cases of tests/test_program_input.py) against the installed hidem and print its counts:
cases, refused (ValueError or HidemError; the program: exit status 1 or 2), refused
clearly (the message names the parameter, the value or the rule), state unchanged.

    python bench/bad_input.py            # the counts
    python bench/bad_input.py -v         # and one line per case

A case that does not return within ``--timeout`` seconds counts as hung (the code before
issue 17 looped for ever on ``run(chunk=0)``).
"""

from __future__ import annotations

import argparse
import importlib.util
import signal
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent / "tests"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, TESTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(TESTS))
    spec.loader.exec_module(mod)
    return mod


class _Hung(Exception):
    pass


def _alarm(signum, frame):
    raise _Hung


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--timeout", type=int, default=10, help="seconds a case may take")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGALRM, _alarm)
    rows = []
    py = _load("test_bad_input")
    for case in py.CASES:
        with tempfile.TemporaryDirectory() as tmp:
            signal.alarm(args.timeout)
            try:
                r = py.attempt(case, Path(tmp))
            except _Hung:
                r = {"case": case[0], "raised": "hung", "message": "", "clear": False,
                     "unchanged": False}
            finally:
                signal.alarm(0)
        r["layer"] = "python"
        r["refused"] = r["raised"] in ("ValueError", "HidemError")
        rows.append(r)
    try:
        prog = _load("test_program_input")
    except (ImportError, FileNotFoundError):
        prog = None
    if prog is not None:
        for case in prog.CASES:
            with tempfile.TemporaryDirectory() as tmp:
                r = prog.attempt(case, Path(tmp))
            r["layer"] = "program"
            rows.append(r)
    for layer in ("python", "program"):
        sel = [r for r in rows if r["layer"] == layer]
        if not sel:
            continue
        if args.verbose:
            for r in sel:
                mark = "ok " if (r["clear"] and r["unchanged"]) else "BAD"
                print(f"{mark} {layer:7s} {r['case']:34s} {str(r['raised']):14s} "
                      f"{r['message'][:90]!r}")
        print(f"{layer}: cases {len(sel)}, refused {sum(r['refused'] for r in sel)}, "
              f"refused clearly {sum(r['clear'] for r in sel)}, state unchanged "
              f"{sum(r['unchanged'] for r in sel)}")
    bad = [r for r in rows if not (r["clear"] and r["unchanged"])]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
