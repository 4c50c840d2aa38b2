"""The ``microcosim`` command line.

    microcosim list                                  # built-in systems and block classes
    microcosim run chevbot_1d --out results/c1       # run a built-in system with its defaults
    microcosim run my_diagram.py:build --duration 0.01 --step 1e-6 --master jacobi
    microcosim run chevbot_1d --set body.mu_s=0.2 --n 100
    microcosim show chevbot_1d --dot > d.dot         # the diagram as text or graphviz DOT

Exit codes: 0 success, 1 simulation or model error, 2 bad usage (bad arguments or values, unknown
system, missing file, an output folder in use). ``--debug`` (or ``MICROCOSIM_DEBUG=1``) prints the
full traceback of an error. ``run`` writes into a fresh folder (a non-empty ``--out`` is refused
unless ``--force``, which replaces it atomically) and marks ``summary.json`` ``complete``,
``interrupted`` (Ctrl-C, SIGTERM: every computed row is kept) or ``failed`` with the reason.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import traceback
import uuid
from pathlib import Path

from . import registry
from .errors import MicrocosimError, ParameterError, ResourceError, SimulationError

log = logging.getLogger("microcosim")

#: a run planned with more internal steps than this gets a warning
STEP_WARNING = 1e9


class UsageError(Exception):
    """Bad command-line usage (exit code 2)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM received: handled like Ctrl-C (results kept, summary marked interrupted)."""


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text


def _parse_sets(items):
    values = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"--set expects block.variable=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if "." not in k or not all(k.split(".")):
            raise UsageError(f"--set expects block.variable=value, got {item!r}")
        values[k] = _parse_value(v.strip())
    return values


def load_target(target: str):
    """A built-in system name, or ``file.py`` / ``file.py:attr`` / ``package.module:attr`` that gives
    a Diagram, a DiagramBuilder, a Block, or a function returning one. Returns (system, spec|None).
    An unknown system, a missing file or attribute raises :class:`UsageError`."""
    from .block import Block
    from .diagram import DiagramBuilder
    path, _, attr = target.partition(":")
    if path.endswith(".py"):
        p = Path(path)
        if not p.is_file():
            raise UsageError(f"no such file: {path}")
        spec = importlib.util.spec_from_file_location(p.stem, p)
        mod = importlib.util.module_from_spec(spec)
        sys.path.insert(0, str(p.parent.resolve()))
        try:
            spec.loader.exec_module(mod)
        finally:
            sys.path.pop(0)
    elif attr:
        try:
            mod = importlib.import_module(path)
        except ModuleNotFoundError as e:
            if e.name and path.startswith(e.name):
                raise UsageError(f"no module {path!r} (target {target!r})") from None
            raise
    else:
        try:
            s = registry.get_system(target)
        except KeyError as e:
            raise UsageError(e.args[0] if e.args else f"no built-in system {target!r}") from None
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
        raise UsageError(f"{target}: {name} is a {type(obj).__name__}, not a Diagram or Block")
    raise UsageError(f"{target}: define `diagram` (a Diagram) or `build()` returning one, or name it "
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


# ---------------------------------------------------------------------------------------- run
def _positive(name, value):
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{name} must be a positive number of seconds, got {value!r}")
    return value


def _claim_folder(out: Path, force: bool, explicit: bool) -> Path:
    """A fresh output folder, claimed by creating its summary.json exclusively (so two runs can
    never write into one folder). A non-empty folder is refused unless ``force`` (then it is
    renamed away in one step and deleted); without an explicit ``--out`` the next free
    ``<name>-2``, ``<name>-3``, ... is used instead."""
    if not explicit and not force:
        base, i = out, 1
        while out.exists() and any(out.iterdir()):
            i += 1
            out = base.with_name(f"{base.name}-{i}")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    old = None
    if out.exists() and any(out.iterdir()):
        if not force:
            raise UsageError(f"output folder {out} is not empty (another run's results?); choose a new "
                             f"--out or give --force to replace it")
        old = out.with_name(f".{out.name}.replaced-{uuid.uuid4().hex[:8]}")
        os.replace(out, old)               # atomic: readers see the old folder or none
    out.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(out / "summary.json", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise UsageError(f"output folder {out} was just claimed by another run; choose a new --out") from None
    with os.fdopen(fd, "w") as f:
        json.dump({"status": "running", "pid": os.getpid()}, f)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return out


def write_summary(out: Path, summary: dict) -> Path:
    """Write ``summary.json`` atomically (a temporary file, then ``os.replace``)."""
    path = out / "summary.json"
    tmp = out / f".summary.json.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2, default=_json_default)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _json_default(o):
    try:
        import numpy as np
        if isinstance(o, np.ndarray):
            return o.tolist() if o.size <= 64 else f"array{o.shape}"
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    return str(o)


def git_commit() -> str | None:
    """The commit of the source tree microcosim runs from, if it is a git checkout."""
    src = Path(__file__).resolve().parents[1]
    if not (src / ".git").exists():
        return None
    try:
        r = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5)
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    return r.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _internal_step_warnings(sim, duration) -> list[str]:
    """Parameters named like an internal step (``dt*``, ``*_step``, unit s) implying more than
    :data:`STEP_WARNING` internal steps over the run."""
    import numpy as np
    out = []
    for b, ctx in sim.engine.contexts.items():
        blk = sim.diagram.blocks[b]
        for name, var in blk.parameters.items():
            if var.unit != "s" or not (name.startswith("dt") or name.endswith("_step")):
                continue
            v = np.asarray(ctx.__dict__[name], float)
            if v.size and np.all(v > 0):
                steps = duration / float(v.min())
                if steps > STEP_WARNING:
                    out.append(f"{b}.{name} = {float(v.min()):g} s implies about {steps:.3g} internal steps "
                               f"over {duration:g} s (more than {STEP_WARNING:.0e}): this run may take very long")
    return out


def cmd_run(args):
    from .simulator import Simulator
    system, spec = load_target(args.target)
    duration = _positive("--duration", args.duration if args.duration is not None else
                         (spec.duration if spec else None))
    step = _positive("--step", args.step if args.step is not None else (spec.step if spec else None))
    user_interval = _positive("--interval", args.interval)
    if duration is None or step is None:
        raise UsageError("--duration and --step are required for a diagram file")
    if args.n is not None and args.n < 1:
        raise UsageError(f"--n must be >= 1, got {args.n}")
    master = args.master or (spec.master if spec else "gauss-seidel")
    record = [r.strip() for r in args.record.split(",") if r.strip()] if args.record else \
        (spec.record if spec else None)
    notes = []
    interval = user_interval if user_interval is not None else (spec.interval if spec else None)
    if interval is not None and step > interval:
        if user_interval is not None and args.step is not None:
            raise UsageError(f"--step {step:g} s is larger than --interval {interval:g} s: record points "
                             f"would cut every step to the interval; give --interval >= --step")
        if args.step is not None:       # the user's step beats the system's default interval
            notes.append(f"record interval raised from the system's {interval:g} s to the step {step:g} s")
            interval = step
        else:
            raise UsageError(f"--interval {interval:g} s is smaller than the system's step {step:g} s; "
                             f"give a --step <= --interval")
    steps_cut = interval is not None and master != "variable-step" and \
        (round(interval / step) * step - interval) > 1e-9 * interval
    n = args.n if args.n is not None else (spec.n if spec else 1)
    values = dict(spec.values(n)) if spec and spec.values else {}
    sets = _parse_sets(args.set)
    values.update(sets)
    commit = git_commit()
    meta = {"system": args.target, "parameters": sets, "master": master, "duration_s": duration,
            "step_s": step, "n": n, "git_commit": commit}
    try:
        sim = Simulator(system, master=master, step=step, n=n, values=values, record=record,
                        interval=interval, progress=None if not args.quiet else False, meta=meta,
                        realtime=args.realtime)
        plan = sim.check_run(duration)
    except (ParameterError, ResourceError, SimulationError) as e:   # values, settings, record names
        raise UsageError(str(e)) from None
    out = _claim_folder(Path(args.out or f"results/{Path(args.target.split(':')[0]).stem}"), args.force,
                        explicit=args.out is not None)
    sim.output_dir = out
    from .simulator import _version
    summary = {"status": "failed", "reason": None, "system": args.target, "duration_s": duration,
               "step_s": step, "interval_s": sim.interval, "master": master, "n": n, "parameters": sets,
               "notes": notes, "warnings": [], "version": _version(), "git_commit": commit,
               "files": [str(sim.stream_path)]}
    try:
        warnings = []
        if plan["steps"] and plan["steps"] > STEP_WARNING:
            warnings.append(f"{plan['steps']:.3g} communication steps planned (more than "
                            f"{STEP_WARNING:.0e}): this run may take very long")
        warnings += _internal_step_warnings(sim, duration)
        for w in warnings:
            print(f"microcosim: warning: {w}", file=sys.stderr)
        summary["warnings"] = warnings
        summary["interval_s"] = sim.interval
        summary["steps_cut_by_record_points"] = bool(steps_cut)
        t_wall = time.perf_counter()
        res = None
        try:
            res = sim.run(duration)
        except KeyboardInterrupt as e:
            res = getattr(e, "result", None)
            summary["status"] = "interrupted"
            summary["reason"] = "SIGTERM" if isinstance(e, Terminated) else "SIGINT (Ctrl-C)"
            raise
        except MicrocosimError as e:
            res = getattr(e, "result", None)
            summary["reason"] = f"{type(e).__name__}: {e}"
            raise
        finally:
            try:
                sim.close()
            except Exception as e:  # noqa: BLE001 - a terminate() error must not hide the run's
                log.warning("closing the run: %s", e)
            summary["wall_time_s"] = round(time.perf_counter() - t_wall, 3)
            summary["block_steps"] = sim.engine.stats["block_steps"]
            summary.update(_stats_of(sim, res))
        csv = res.to_csv(out / "results.csv") if args.csv else None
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
        summary["status"] = "complete"
    finally:
        try:
            write_summary(out, summary)
        except OSError as e:
            print(f"microcosim: error: cannot write {out / 'summary.json'}: {e.strerror or e}", file=sys.stderr)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 0


def _stats_of(sim, res) -> dict:
    d = {"stats": sim.stats}
    if res is not None:
        d.update({k: v for k, v in res.meta.items() if k.startswith("realtime")})
        d["samples"] = len(res)
        d["t_reached_s"] = float(res.time[-1]) if len(res) else None
    return d


def build_parser():
    ap = argparse.ArgumentParser(prog="microcosim", description="Co-simulation of laser-driven microrobots.")
    ap.add_argument("--debug", action="store_true", help="print the full traceback of an error")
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
    p.add_argument("--interval", type=float, help="record interval [s] (>= --step)")
    p.add_argument("--out", help="output folder, new or empty (default: a fresh results/<target>[-N])")
    p.add_argument("--force", action="store_true", help="replace a non-empty --out")
    p.add_argument("--csv", action="store_true", help="also write results.csv")
    p.add_argument("--no-plot", action="store_true", help="do not write PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--realtime", type=float, metavar="RATE",
                   help="pace the run to the wall clock (1.0 = real time); overruns are reported")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_run)
    registry.add_commands(sub)
    return ap


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:             # argparse: --help (0) or bad usage (2)
        return int(e.code or 0) if isinstance(e.code, int) or e.code is None else 2
    debug = getattr(args, "debug", False) or bool(os.environ.get("MICROCOSIM_DEBUG"))
    if not logging.getLogger().handlers and not log.handlers:
        logging.basicConfig(level=logging.DEBUG if debug else logging.WARNING,
                            format="microcosim: %(levelname)s: %(message)s")
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    old_term = None
    try:
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:                  # not the main thread
        pass
    try:
        return int(args.func(args) or 0)
    except UsageError as e:
        if debug:
            traceback.print_exc()
        print(f"microcosim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"microcosim: interrupted ({'SIGTERM' if isinstance(e, Terminated) else 'Ctrl-C'}); "
              f"every row computed so far is kept", file=sys.stderr)
        return 130 if not isinstance(e, Terminated) else 143
    except BrokenPipeError:             # `microcosim show x | head`: the reader left; stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return 0
    except (MicrocosimError, ImportError) as e:     # ImportError: an optional extra is missing
        if debug:
            traceback.print_exc()
        print(f"microcosim: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - anything else: one line, the traceback with --debug
        if debug:
            traceback.print_exc()
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"microcosim: error: {type(e).__name__}: {msg} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1
    finally:
        if old_term is not None:
            try:
                signal.signal(signal.SIGTERM, old_term)
            except ValueError:
                pass


if __name__ == "__main__":
    sys.exit(main())
