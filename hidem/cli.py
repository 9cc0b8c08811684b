"""The ``hidem`` command line (pyproject: ``hidem = "hidem.cli:main"``).

::

    hidem run input.nml              run the standalone program, streaming its output
    hidem convert snap_*.bin -o out.h5   program snapshots -> HDF5 trajectory + XDMF
    hidem render traj.h5 --frame -1 -o f.png
    hidem info traj.h5               what a trajectory (or snapshot, or input) holds
    hidem xdmf traj.h5               (re)write the XDMF file of a trajectory
    hidem docs formats               print a document shipped with hidem (formats, checkpoint)

Other modules add subcommands: ``register(name, add_arguments, run, help)`` here, or,
for the modules named in ``PLUGIN_MODULES`` (imported lazily when the parser is built,
skipped when absent), a module-level ``register_cli(register)`` function.
``add_arguments(parser)`` fills an argparse sub-parser; ``run(args)`` does the work and
returns the exit status (None counts as 0).
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from typing import Callable, Optional, Sequence

__all__ = ["main", "register", "SUBCOMMANDS", "PLUGIN_MODULES", "build_parser"]

#: name -> (add_arguments, run, help)
SUBCOMMANDS: dict = {}
#: modules that may register subcommands (``demo``, ``accuracy``, ``view``) via
#: ``register_cli``
PLUGIN_MODULES = ("hidem.scenes", "hidem.accuracy", "hidem.demo", "hidem.view")


def register(name: str, add_arguments: Callable, run: Callable, help: str = "") -> None:
    """Register a subcommand ``hidem <name>``; a later registration of the same name
    replaces the earlier one."""
    if not (isinstance(name, str) and re.fullmatch(r"[a-z][a-z0-9_-]*", name)):
        raise ValueError(f"subcommand name {name!r} must be a lower-case word "
                         f"(letters, digits, - and _)")
    if not (callable(add_arguments) and callable(run)):
        raise ValueError(f"subcommand {name!r}: add_arguments and run must be callables")
    SUBCOMMANDS[name] = (add_arguments, run, help)


def _load_plugins() -> None:
    for mod in PLUGIN_MODULES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name == mod or (e.name and mod.startswith(e.name + ".")):
                continue  # not (yet) part of this installation
            print(f"hidem: warning: the subcommands of {mod} are unavailable: {e}",
                  file=sys.stderr)
            continue
        except Exception as e:  # a broken plugin must not break the other commands
            print(f"hidem: warning: the subcommands of {mod} are unavailable: {e}",
                  file=sys.stderr)
            continue
        hook = getattr(m, "register_cli", None)
        if callable(hook):
            try:
                hook(register)
            except Exception as e:
                print(f"hidem: warning: {mod}.register_cli failed: {e}", file=sys.stderr)


# ---- the built-in subcommands ---------------------------------------------------------

def _run_args(p):
    p.add_argument("input", help="the namelist input (its keys: `hidem docs formats`)")
    p.add_argument("--cwd", default=None,
                   help="folder to run in (default: the input's folder; relative file "
                        "names of the input are relative to it)")
    p.add_argument("--timeout", type=float, default=None, help="seconds before it is killed")


def _run(args):
    from .io.program import run_program  # noqa: PLC0415
    res = run_program(args.input, cwd=args.cwd, timeout=args.timeout, stream=True)
    print(f"hidem run: {res.seconds:.3f} s; final snapshot {res.final}"
          + (f", {len(res.snapshots)} intermediate" if res.snapshots else ""))
    return 0


def _convert_args(p):
    p.add_argument("snapshots", nargs="+", help="snapshot files (or glob patterns)")
    p.add_argument("-o", "--output", required=True, help="the HDF5 file to write")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--input", default="auto",
                   help="the program input that made them, for materials and wall "
                        "geometry (default: run.nml beside the snapshots, if any)")
    g.add_argument("--no-input", action="store_true", help="use no program input")
    p.add_argument("--no-xdmf", action="store_true", help="write no XDMF file")


def _convert(args):
    from .io.program import snapshots_to_hdf5  # noqa: PLC0415
    from .io.hdf5 import trajectory_info  # noqa: PLC0415
    out = snapshots_to_hdf5(args.snapshots, args.output,
                            nml=None if args.no_input else args.input,
                            xdmf=not args.no_xdmf)
    info = trajectory_info(out)
    print(f"hidem convert: {info['frames']} frames of {info['particles']} particles -> {out}")
    return 0


def _size(text: str):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: give WIDTHxHEIGHT, e.g. 800x800") \
            from None
    return (w, h)


def _view(text: str):
    if "," in text:
        try:
            e, a = (float(x) for x in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"view {text!r}: give front, side, top or "
                                             f"ELEV,AZIM in degrees") from None
        return (e, a)
    return text


def _render_args(p):
    p.add_argument("source", help="an HDF5 trajectory or a program snapshot (.bin)")
    p.add_argument("-o", "--output", required=True, help="the PNG to write")
    p.add_argument("--frame", type=int, default=-1, help="frame of a trajectory (-1: last)")
    p.add_argument("--view", type=_view, default="auto",
                   help="auto (along a cylinder's or drum's axis, else front), front, side, "
                        "top or ELEV,AZIM")
    p.add_argument("--color-by", default="material", choices=["material", "speed", "id"])
    p.add_argument("--size", type=_size, default=(800, 800), help="WIDTHxHEIGHT pixels")
    p.add_argument("--no-walls", action="store_true", help="leave the walls out")
    p.add_argument("--title", default=None)


def _render(args):
    from .io.render import render_frame  # noqa: PLC0415
    out = render_frame(args.source, args.output, view=args.view, color_by=args.color_by,
                       walls=not args.no_walls, size=args.size, title=args.title,
                       frame=args.frame)
    print(f"hidem render: {out}")
    return 0


def _info_args(p):
    p.add_argument("path", help="an HDF5 trajectory, a program snapshot (.bin) or a "
                                "program input (.nml)")
    p.add_argument("--json", action="store_true", help="print JSON")


def _jsonable(x):
    import numpy as np  # noqa: PLC0415
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, bytes):
        return x.decode(errors="replace")
    if hasattr(x, "__fspath__"):
        return str(x)
    return x


def _info(args):
    from pathlib import Path  # noqa: PLC0415
    p = Path(args.path)
    suffix = p.suffix.lower()
    if suffix == ".bin":
        from .io.program import read_snapshot  # noqa: PLC0415
        s = read_snapshot(p)
        info = {"path": str(p), "kind": "snapshot", "version": s["version"], "step": s["step"],
                "time": s["time"], "particles": len(s["id"]), "walls": len(s["walls"]),
                "energies": s["energies"]}
    elif suffix == ".nml":
        from .io.program import read_program_input  # noqa: PLC0415
        inp = read_program_input(p)
        info = {"path": str(p), "kind": "program input", "run": inp["run"],
                "materials": inp["materials"],
                "walls": [w["kind"] for w in inp["walls"]]}
    else:
        from .io.hdf5 import trajectory_info  # noqa: PLC0415
        info = trajectory_info(p)
        info["kind"] = "trajectory"
    if args.json:
        print(json.dumps(_jsonable(info), indent=1))
        return 0
    if info["kind"] == "trajectory":
        print(f"{info['path']}: hidem trajectory (format {info['format_version']}, "
              f"{info['creator']}), {info['bytes']} bytes")
        print(f"  frames     {info['frames']}" + (
            f"  (step {info['first'][0]} .. {info['last'][0]}, "
            f"t = {info['first'][1]:.6g} .. {info['last'][1]:.6g} s)" if info['frames'] else ""))
        print(f"  particles  {info['particles']}; fields {', '.join(info['fields'])}; "
              f"static {', '.join(info['static'])}")
        if info["walls"]:
            print(f"  walls      {len(info['walls'])}: {', '.join(info['walls'])}")
        if info["contacts"] is not None:
            print(f"  contacts   {info['contacts']} stored")
        if info["energies"]:
            print(f"  energies   {', '.join(info['energies'])}")
        par = info["parameters"]
        if par:
            keys = [k for k in ("law", "dt", "skin", "gravity", "regions") if k in par]
            print("  parameters " + "; ".join(f"{k} = {_jsonable(par[k])}" for k in keys))
    else:
        for k, v in info.items():
            print(f"{k:>10}: {_jsonable(v)}")
    return 0


def _xdmf_args(p):
    p.add_argument("trajectory", help="the HDF5 trajectory")
    p.add_argument("-o", "--output", default=None, help="the XDMF file (default: beside it)")
    p.add_argument("--check", action="store_true", help="validate it after writing")


def _xdmf(args):
    from .io.xdmf import validate_xdmf, write_xdmf  # noqa: PLC0415
    out = write_xdmf(args.trajectory, args.output)
    if args.check:
        n = len(validate_xdmf(out))
        print(f"hidem xdmf: {out} ({n} dataset references checked)")
    else:
        print(f"hidem xdmf: {out}")
    return 0


#: the documents the package ships (meson.build installs them into hidem/docs)
SHIPPED_DOCS = ("formats", "checkpoint")


def _docs_args(p):
    p.add_argument("name", nargs="?", default=None, choices=SHIPPED_DOCS,
                   help="the document (default: list them)")
    p.add_argument("--path", action="store_true", help="print its path only")


def _docs(args):
    from pathlib import Path  # noqa: PLC0415
    here = Path(__file__).resolve().parent
    # installed: hidem/docs/; run from a source tree: the repository's docs/
    folder = next((d for d in (here / "docs", here.parent / "docs")
                   if (d / "formats.md").is_file()), None)
    if folder is None:
        raise ValueError(f"the documents are not installed beside {here} (reinstall hidem)")
    if args.name is None:
        for name in SHIPPED_DOCS:
            print(f"{name:12s} {folder / (name + '.md')}")
        return 0
    path = folder / f"{args.name}.md"
    print(path if args.path else path.read_text(), end="\n" if args.path else "")
    return 0


register("run", _run_args, _run, "run the standalone program on a namelist input")
register("convert", _convert_args, _convert, "program snapshots -> HDF5 trajectory (+ XDMF)")
register("render", _render_args, _render, "a PNG of one frame")
register("info", _info_args, _info, "what a trajectory, snapshot or input holds")
register("xdmf", _xdmf_args, _xdmf, "(re)write the XDMF file of a trajectory")
register("docs", _docs_args, _docs, "print a document shipped with hidem: formats "
         "(namelist, binary files, HDF5, XDMF), checkpoint")


def build_parser(plugins: bool = True) -> argparse.ArgumentParser:
    """The argparse parser with every registered subcommand (plugins loaded first)."""
    if plugins:
        _load_plugins()
    parser = argparse.ArgumentParser(
        prog="hidem", description="hidem: high-speed Discrete Element Method for spheres")
    try:
        from . import __version__  # noqa: PLC0415
    except Exception:  # pragma: no cover
        __version__ = "?"
    parser.add_argument("--version", action="version", version=f"hidem {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command")
    for name, (add_arguments, run, help_) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        add_arguments(sp)
        sp.set_defaults(_run=run)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``hidem`` command; returns the exit status (0 success, 1 an
    error, whose message goes to stderr, 2 a usage error, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    from .errors import HidemError  # noqa: PLC0415
    try:
        rc = args._run(args)
    except (HidemError, ValueError, OSError) as e:
        print(f"hidem {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hidem {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
