"""The ``microcosim`` command line.

    microcosim list                                  # built-in systems and block classes
    microcosim run chevbot_1d --out results/         # run a built-in system with its defaults
    microcosim run my_diagram.py:build --duration 0.01 --step 1e-6 --master jacobi
    microcosim run chevbot_1d --set body.mu_s=0.2 --n 100
    microcosim show chevbot_1d --dot > d.dot         # the diagram as text or graphviz DOT

Exit codes: 0 success, 1 simulation or model error, 2 bad usage (argparse convention).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import json
import sys
import time
from pathlib import Path

from . import registry
from .errors import MicrocosimError


class UsageError(Exception):
    """Bad command-line usage (exit code 2)."""


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _parse_sets(items):
    values = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"--set expects block.variable=value, got {item!r}")
        k, v = item.split("=", 1)
        values[k.strip()] = _parse_value(v.strip())
    return values


def load_target(target: str):
    """A built-in system name, or ``file.py`` / ``file.py:attr`` / ``package.module:attr`` that gives
    a Diagram, a DiagramBuilder, a Block, or a function returning one. Returns (system, spec|None)."""
    from .block import Block
    from .diagram import DiagramBuilder
    path, _, attr = target.partition(":")
    if path.endswith(".py"):
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"no such file: {path}")
        spec = importlib.util.spec_from_file_location(p.stem, p)
        mod = importlib.util.module_from_spec(spec)
        sys.path.insert(0, str(p.parent.resolve()))
        try:
            spec.loader.exec_module(mod)
        finally:
            sys.path.pop(0)
    elif attr:
        mod = importlib.import_module(path)
    else:
        s = registry.get_system(target)
        return s.factory(), s
    names = [attr] if attr else ["diagram", "build", "system", "make_diagram"]
    for name in names:
        obj = getattr(mod, name, None)
        if obj is None:
            continue
        if callable(obj) and not isinstance(obj, (Block, DiagramBuilder)):
            obj = obj()
        if isinstance(obj, DiagramBuilder):
            obj = obj.build()
        if isinstance(obj, Block):
            return obj, None
        raise TypeError(f"{target}: {name} is a {type(obj).__name__}, not a Diagram or Block")
    raise AttributeError(f"{target}: define `diagram` (a Diagram) or `build()` returning one, or name it "
                         f"as file.py:attribute")


def cmd_list(args):
    specs = registry.systems()
    print("built-in systems:")
    for name, s in sorted(specs.items()):
        print(f"  {name:18s} {s.description}  [default {s.duration:g} s, step {s.step:g} s, {s.master}]")
    if not specs:
        print("  (none)")
    if args.blocks:
        print("blocks:")
        for qual, cls in registry.block_classes().items():
            doc = (cls.__doc__ or "").strip().splitlines()
            print(f"  {qual:45s} {doc[0] if doc else ''}")
    return 0


def cmd_show(args):
    system, _ = load_target(args.target)
    from .simulator import as_diagram
    d = as_diagram(system)
    print(d.to_dot() if args.dot else d.to_text())
    return 0


def cmd_run(args):
    from .simulator import Simulator
    system, spec = load_target(args.target)
    duration = args.duration if args.duration is not None else (spec.duration if spec else None)
    step = args.step if args.step is not None else (spec.step if spec else None)
    if duration is None or step is None:
        raise UsageError("--duration and --step are required for a diagram file")
    master = args.master or (spec.master if spec else "gauss-seidel")
    record = args.record.split(",") if args.record else (spec.record if spec else None)
    interval = args.interval if args.interval is not None else (spec.interval if spec else None)
    out = Path(args.out or f"results/{Path(args.target.split(':')[0]).stem}")
    out.mkdir(parents=True, exist_ok=True)
    n = args.n if args.n is not None else (spec.n if spec else 1)
    values = dict(spec.values(n)) if spec and spec.values else {}
    values.update(_parse_sets(args.set))
    t_wall = time.perf_counter()
    sim = Simulator(system, master=master, step=step, n=n, values=values, record=record,
                    interval=interval, output_dir=out, progress=None if not args.quiet else False,
                    realtime=args.realtime)
    try:
        res = sim.run(duration)
    finally:
        sim.close()
    wall = time.perf_counter() - t_wall
    csv = res.to_csv(out / "results.csv") if args.csv else None
    summary = {"system": args.target, "duration_s": duration, "step_s": step, "master": master, "n": n,
               "samples": len(res), "wall_time_s": round(wall, 3),
               "block_steps": sim.engine.stats["block_steps"], "files": [str(out / "results.mcr")]}
    summary.update({k: v for k, v in res.meta.items() if k.startswith("realtime")})
    if csv:
        summary["files"].append(str(csv))
    if spec and spec.postprocess:
        summary.update(spec.postprocess(res, out) or {})
    if not args.no_plot:
        from .plotting import plot_result
        plots = spec.plots if spec and spec.plots else [(None, None)]
        for i, (title, names) in enumerate(plots):
            p = plot_result(res, names=names, path=out / (f"plot{i}.png" if len(plots) > 1 else "plot.png"),
                            title=title or f"{args.target} ({master}, h={step:g} s)")
            summary["files"].append(str(p))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 0


def build_parser():
    ap = argparse.ArgumentParser(prog="microcosim", description="Co-simulation of laser-driven microrobots.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("list", help="list built-in systems (and blocks with --blocks)")
    p.add_argument("--blocks", action="store_true", help="also list block classes")
    p.set_defaults(func=cmd_list)
    p = sub.add_parser("show", help="print a system's diagram as text or DOT")
    p.add_argument("target", help="built-in system name or file.py[:attr]")
    p.add_argument("--dot", action="store_true", help="graphviz DOT instead of text")
    p.set_defaults(func=cmd_show)
    p = sub.add_parser("run", help="simulate a built-in system or a diagram from a Python file")
    p.add_argument("target", help="built-in system name, file.py[:attr] or module:attr")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the system's)")
    p.add_argument("--step", type=float, help="communication step [s] (default: the system's)")
    p.add_argument("--master", choices=["gauss-seidel", "jacobi", "multi-rate", "variable-step"])
    p.add_argument("--n", type=int, help="batch size: independent instances (default: the system's)")
    p.add_argument("--set", action="append", metavar="BLOCK.VAR=VALUE", help="set a value (repeatable)")
    p.add_argument("--record", help="comma-separated signals to record (default: the system's)")
    p.add_argument("--interval", type=float, help="record interval [s]")
    p.add_argument("--out", help="output directory (default results/<target>)")
    p.add_argument("--csv", action="store_true", help="also write results.csv")
    p.add_argument("--no-plot", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--realtime", type=float, metavar="RATE", help="pace to the wall clock (1.0 = real time)")
    p.set_defaults(func=cmd_run)
    registry.add_commands(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as e:
        ap.print_usage(sys.stderr)
        print(f"microcosim: error: {e}", file=sys.stderr)
        return 2
    except (MicrocosimError, KeyError, FileNotFoundError, AttributeError, TypeError, ValueError,
            ImportError) as e:           # ImportError: an optional extra (e.g. torch) is missing
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"microcosim: error: {msg}", file=sys.stderr)
        if "MICROCOSIM_DEBUG" in __import__("os").environ:
            raise
        return 1
    except KeyboardInterrupt:
        print("microcosim: interrupted; results written so far are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
