"""``microcosim identify data.csv --poles N --zeros M [--delay]``: fit, report, plot.

Register in another argparse CLI with ``add_parser(subparsers)`` and dispatch with ``run(args)``;
or call ``main(argv)`` directly (``python -m cosim.ident.cli ...``). Exit codes: 0 ok, 1 the fit failed,
2 bad usage (argparse) or unreadable data.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DESCRIPTION = ("Identify a continuous-time transfer function from a CSV of time, input and output "
               "columns (header row required); writes a report, a fit plot (data vs model, "
               "residuals, correlation tests) and the model as JSON.")


def _configure(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("data", help="CSV file with a header row (columns t,u,y by default)")
    p.add_argument("--poles", type=int, required=True, help="number of poles (>= 1)")
    p.add_argument("--zeros", type=int, default=0, help="number of zeros (0 <= zeros <= poles)")
    p.add_argument("--delay", nargs="?", const="estimate", default=None, metavar="SECONDS",
                   help="estimate an input delay (no value) or fix it to SECONDS")
    p.add_argument("--max-delay", type=float, default=None, help="largest delay searched [s]")
    p.add_argument("--hold", choices=("zoh", "foh"), default="zoh",
                   help="input between samples: held (zoh) or linear (foh)")
    p.add_argument("--time-col", default=None, help="time column (default t/time or the 1st)")
    p.add_argument("--input-col", default=None, help="input column (default u/input or the 2nd)")
    p.add_argument("--output-col", default=None, help="output column (default y/output or the 3rd)")
    p.add_argument("--experiment-col", default=None,
                   help="column whose value splits the rows into several experiments")
    p.add_argument("--confidence", type=float, default=0.95, help="confidence level of the intervals")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: <data stem>_ident next to the data)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG plot")
    p.add_argument("-q", "--quiet", action="store_true", help="do not print the report")
    return p


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``identify`` sub-command to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("identify", help="identify a transfer function from CSV data",
                              description=DESCRIPTION)
    _configure(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Execute a parsed ``identify`` command; returns the exit code."""
    from .data import read_csv
    from .tfest import tfest
    path = Path(args.data)
    if not path.is_file():
        print(f"identify: no such file: {path}", file=sys.stderr)
        return 2
    if args.poles < 1 or not (0 <= args.zeros <= args.poles):
        print(f"identify: need --poles >= 1 and 0 <= --zeros <= --poles "
              f"(got {args.poles}, {args.zeros})", file=sys.stderr)
        return 2
    if not (0.0 < args.confidence < 1.0):
        print(f"identify: --confidence must be strictly between 0 and 1, got {args.confidence!r}",
              file=sys.stderr)
        return 2
    if args.max_delay is not None and not (args.max_delay >= 0.0):
        print(f"identify: --max-delay must be >= 0 s, got {args.max_delay!r}", file=sys.stderr)
        return 2
    delay = args.delay
    if delay is not None and delay != "estimate":
        try:
            delay = float(delay)
        except ValueError:
            print(f"identify: --delay takes no value (estimate) or a number of seconds, got {delay!r}",
                  file=sys.stderr)
            return 2
    try:
        exps = read_csv(path, args.time_col, args.input_col, args.output_col, args.experiment_col)
    except (ValueError, KeyError, OSError) as exc:
        print(f"identify: cannot read {path}: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # pandas parser errors and the like
        print(f"identify: cannot read {path}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    cols = exps[0].meta.get("columns", ()) if exps else ()
    if len(set(cols)) < len(cols):
        print(f"identify: {path}: the time, input and output columns must differ, got {cols}; name "
              f"them with --time-col/--input-col/--output-col", file=sys.stderr)
        return 2
    span = min(float(e.t[-1] - e.t[0]) for e in exps) if exps else 0.0
    for name, value in (("--delay", delay if isinstance(delay, float) else None), ("--max-delay", args.max_delay)):
        if value is not None and not (0.0 <= value < span):
            print(f"identify: {name} {value!r} s must be >= 0 and shorter than the data "
                  f"({span:.6g} s)", file=sys.stderr)
            return 2
    try:
        est = tfest(exps, args.poles, args.zeros, delay=delay, hold=args.hold,
                    max_delay=args.max_delay, confidence=args.confidence)
    except Exception as exc:
        print(f"identify: fit failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else path.with_name(path.stem + "_ident")
    out.mkdir(parents=True, exist_ok=True)
    report = est.report()
    (out / "report.txt").write_text(report + "\n")
    model = {"num": est.num.tolist(), "den": est.den.tolist(), "delay": est.delay,
             "hold": est.hold, "params": est.params,
             "stderr": dict(zip(est.names, est.stderr.tolist())),
             "ci": {k: v.tolist() for k, v in zip(est.names, est.ci)},
             "confidence": est.confidence, "fit_percent": est.fit_percent, "fits": est.fits,
             "aic": est.aic, "bic": est.bic, "sigma": est.sigma, "n_samples": est.n_samples,
             "whiteness_p": est.residual_test["whiteness_p"],
             "independence_p": est.residual_test["independence_p"],
             "misalignment_suspected": est.misalignment_suspected, "data": str(path)}
    (out / "model.json").write_text(json.dumps(model, indent=2))
    if not args.no_plot:
        est.plot(out / "fit.png")
    if not args.quiet:
        print(report)
        print(f"wrote {out / 'report.txt'}, {out / 'model.json'}"
              + ("" if args.no_plot else f", {out / 'fit.png'}"))
    return 0


def main(argv=None) -> int:
    p = _configure(argparse.ArgumentParser(prog="microcosim identify", description=DESCRIPTION))
    try:
        args = p.parse_args(argv)
    except SystemExit as e:        # --help (0) or bad usage (2)
        return int(e.code or 0)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
