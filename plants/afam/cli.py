"""``microcosim afam ...``: the AFAM kinematics from the command line (FK, IK, planner, workspace,
repeatability, Table I grid, b0 bounds, figures). The library is SI (decision D20); lengths on
the command line and in the printed results (text and JSON, keys ending in ``_um``) are in µm, a
display choice (Table I is printed in µm): this module converts at its boundary. ``grid --save``
writes metres.

This module imports only :mod:`argparse` and :mod:`json` at import time (``microcosim --help``
builds every sub-command's parser); the kinematics load when a sub-command runs.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser", "run", "main"]

UM_PER_M = 1e6  #: the display unit of this CLI is µm (exact factor: µm -> m by division, m -> µm by product)
_LENGTHS = ("a0", "b0", "c0", "d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")


def _m(values_um):
    """µm from the command line -> m for the library (None stays None)."""
    if values_um is None:
        return None
    import numpy as np
    return np.asarray(values_um, float) / UM_PER_M


def _um(values_m):
    """m from the library -> µm for display (a list for JSON)."""
    import numpy as np
    return (np.asarray(values_m, float) * UM_PER_M).tolist()


def _params_from_args(args):
    from .model import AFAMParams
    kw = {}
    for name in _LENGTHS:
        v = getattr(args, name, None)
        if v is not None:
            kw[name] = v / UM_PER_M
    if getattr(args, "tip_side", None):
        kw["tip_side"] = -1 if args.tip_side == "down" else 1
    return AFAMParams(**kw)


def _common(sp):
    g = sp.add_argument_group("geometry (µm; defaults: Table I, b0 = a0/2)")
    for name in _LENGTHS:
        g.add_argument(f"--{name}", type=float, default=None, metavar="UM")
    g.add_argument("--tip-side", choices=("down", "up"), default=None,
                   help="which of the two tip solutions of 3-16/3-18/3-19 (default: down)")
    sp.add_argument("--json", action="store_true", help="print machine-readable JSON")


def _levels(text):
    """--levels L means L**4 runs; refuse what cannot fit in memory (>= 64 bytes per run)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    from cosim.simulator import available_memory
    need, avail = 64.0 * n ** 4, 0.8 * available_memory()
    if need > avail:
        raise argparse.ArgumentTypeError(
            f"{n} levels are {n ** 4:.3g} runs needing about {need / 2**30:.3g} GiB, more than the "
            f"{avail / 2**30:.3g} GiB available; use fewer levels")
    return n


def add_parser(subparsers):
    """Register ``afam`` and its subcommands on an argparse ``subparsers`` object."""
    ap = subparsers.add_parser("afam", help="AFAM arm kinematics (seed 3.1-3.2)",
                               description="AFAM arm kinematics: FK, IK, planner, workspace, Table I grid.")
    sub = ap.add_subparsers(dest="afam_cmd", required=True)
    s = sub.add_parser("fk", help="forward kinematics: tip of stage inputs x1 y1 x2 y2 (µm)")
    # positional nargs with a tuple metavar crashes argparse's help and error formatting
    s.add_argument("X", type=float, nargs=4, metavar="X", help="stage inputs x1 y1 x2 y2 (µm)")
    s.add_argument("--backend", choices=("numba", "numpy", "casadi", "ipopt"), default="numba")
    _common(s)
    s = sub.add_parser("ik", help="inverse kinematics: stage inputs for a tip target x y z (µm)")
    s.add_argument("target", type=float, nargs=3, metavar="XYZ", help="tip target x y z (µm)")
    s.add_argument("--x-ref", type=float, nargs=4, default=None, help="inputs to stay nearest to, µm (default 0)")
    s.add_argument("--fix", default=None, help="hold one input instead, e.g. y2=0 (µm)")
    _common(s)
    s = sub.add_parser("plan", help="linear planner (Alg. 3-2) from X0 to a tip target")
    s.add_argument("target", type=float, nargs=3, metavar="XYZ", help="tip target x y z (µm)")
    s.add_argument("--from", dest="X0", type=float, nargs=4, default=None, metavar=("x1", "y1", "x2", "y2"),
                   help="start inputs, µm (default 0)")
    s.add_argument("--step", type=float, default=1.0, help="step length along the line, µm")
    s.add_argument("--plot", default=None, help="PNG of the robot and tip line (like Fig. 3-3)")
    s.add_argument("--stages-plot", default=None, help="PNG of the stage XY trajectories (like Fig. 3-4)")
    _common(s)
    for name, hlp, rng in (("workspace", "tip workspace over the stage range (Fig. 3-6)", 50.0),
                           ("repeatability", "tip spread over the stage resolution (Fig. 3-7)", 0.01)):
        s = sub.add_parser(name, help=hlp)
        s.add_argument("--range", type=float, default=rng, help=f"input range 0..RANGE µm (default {rng})")
        s.add_argument("--levels", type=_levels, default=10, help="levels per input (default 10 -> 10^4 runs)")
        s.add_argument("--plot", default=None, help="PNG path")
        _common(s)
    s = sub.add_parser("grid", help="Table I uncertainty grid, 4,084,101 runs (Fig. 3-5)")
    s.add_argument("--reuse", choices=("none", "a0c0", "translation"), default="a0c0",
                   help="structure reuse: a0c0 = 453,789 KKT solves (default)")
    s.add_argument("--backend", choices=("numba", "numpy"), default="numba")
    s.add_argument("--plot", default=None, help="PNG path")
    s.add_argument("--save", default=None, help="write tips and levels (m) to this .npz")
    _common(s)
    s = sub.add_parser("bounds", help="b0 feasibility bounds (decision D11)")
    _common(s)
    s = sub.add_parser("figures", help="write PNGs like Figs. 3-3 ... 3-7 to a folder")
    s.add_argument("outdir")
    _common(s)
    ap.set_defaults(func=run)
    return ap


def _out(args, obj, text):
    print(json.dumps(obj, indent=1) if args.json else text)


def _params_um(p):
    """The geometry in µm for display, with the tip branch."""
    return {**{k: getattr(p, k) * UM_PER_M for k in _LENGTHS}, "tip_side": p.tip_side}


def run(args):
    """Execute a parsed ``afam`` subcommand; returns an exit code."""
    import numpy as np

    from . import analysis as an
    from .casadi_routes import fk_casadi, fk_ipopt, ik
    from .kkt import fk
    from .planner import plan_line
    p = _params_from_args(args)
    b0 = f"[b0 = {p.b0 * UM_PER_M:g} µm]"
    cmd = args.afam_cmd
    if cmd == "fk":
        X = _m(args.X)
        if args.backend == "casadi":
            tip = fk_casadi(X, p).tip[0]
        elif args.backend == "ipopt":
            tip = fk_ipopt(X, p)[0][0]
        else:
            tip = fk(X, p, backend=args.backend).tip[0]
        t = _um(tip)
        _out(args, {"tip_um": t, "params_um": _params_um(p)},
             f"tip = ({t[0]:.9f}, {t[1]:.9f}, {t[2]:.9f}) µm   {b0}")
    elif cmd == "ik":
        fix = None
        if args.fix:
            k, v = args.fix.split("=")
            fix = {k.strip(): float(v) / UM_PER_M}
        sol = ik(_m(args.target), p, x_ref=_m(args.x_ref), fix=fix)
        _out(args, {"X_um": _um(sol.X), "tip_um": _um(sol.tip)},
             "x1 y1 x2 y2 = " + " ".join(f"{v:.9f}" for v in _um(sol.X)) + " µm")
    elif cmd == "plan":
        plan = plan_line(_m(args.target), _m(args.X0), p, step=args.step / UM_PER_M)
        dev = float(np.max(np.linalg.norm(plan.tip - plan.via, axis=1))) * UM_PER_M
        t = np.asarray(_um(plan.t))
        _out(args, {"via_um": _um(plan.via), "X_um": _um(plan.X), "max_dev_um": dev},
             f"{len(t) - 1} steps over {t[-1]:.3f} µm "
             f"(last {t[-1] - t[-2] if len(t) > 1 else 0:.3f} µm); "
             f"max |FK(IK) - via| = {dev:.2e} µm\nX_end = {np.asarray(_um(plan.X[-1]))} µm")
        if args.plot:
            an.plot_robot(plan, p, args.plot)
        if args.stages_plot:
            an.plot_stage_trajectories(plan, args.stages_plot)
    elif cmd in ("workspace", "repeatability"):
        f = an.workspace if cmd == "workspace" else an.repeatability
        tips, X = f(p, hi=args.range / UM_PER_M, levels=args.levels)
        ext = an.extent(tips)
        unit = "µm" if cmd == "workspace" else "nm"
        e = ext * an.DISPLAY[unit]
        _out(args, {"extent_um": _um(ext), "runs": len(tips)},
             f"{cmd}: {len(tips)} runs, extent {e[0]:.3f} × {e[1]:.3f} × {e[2]:.3f} {unit}  {b0}")
        if args.plot:
            an.plot_cloud(tips, args.plot, title=f"AFAM tip {cmd}", unit=unit,
                          projection="xy" if cmd == "workspace" else "xz")
    elif cmd == "grid":
        g = an.uncertainty_grid(p, reuse=args.reuse, backend=args.backend)
        ext = np.asarray(_um(an.extent(g.tips.reshape(-1, 3))))
        _out(args, {"runs": g.runs, "kkt_solves": g.kkt_solves, "extent_um": ext.tolist(), "seconds": g.seconds},
             f"{g.runs:,} runs ({g.kkt_solves:,} KKT solves) in {g.seconds:.2f} s; extent "
             f"{ext[0]:.3f} × {ext[1]:.3f} × {ext[2]:.3f} µm  {b0}")
        if args.save:
            np.savez_compressed(args.save, tips=g.tips.astype(np.float32), unit=np.array("m"), **g.levels)
        if args.plot:
            an.plot_cloud(g.tips.reshape(-1, 3), args.plot, title="AFAM tip uncertainty (Table I grid)",
                          unit="µm", projection="xy", max_points=200_000)
    elif cmd == "bounds":
        b = {f"{k}_um": v * UM_PER_M for k, v in an.b0_bounds(p).items()}
        _out(args, b, "\n".join(f"{k[:-3]}: {v:.3f} µm" for k, v in b.items()))
    elif cmd == "figures":
        paths = an.write_figures(args.outdir, p)
        _out(args, {"files": paths}, "\n".join(paths))
    return 0


def main(argv=None):
    """Stand-alone entry: ``python -m plants.afam.cli fk 0 0 0 0``."""
    parser = argparse.ArgumentParser(prog="microcosim")
    sub = parser.add_subparsers(dest="cmd", required=True)
    add_parser(sub)
    args = parser.parse_args(["afam"] + list(argv if argv is not None else sys.argv[1:]))
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
