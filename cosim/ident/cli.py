"""``microcosim identify data.csv --poles N --zeros M [--delay]``: fit, report, plots.

``--orders 1-3`` fits every candidate (poles 1..3, zeros 0..poles-1 unless ``--zeros`` is given)
and keeps the best by BIC (``--criterion aic``); ``--freq`` reads frequency-response data
(``f`` with ``re``/``im`` or ``mag``/``phase`` columns) and fits in the frequency domain
(``--modes K``: a sum of K second-order modes); ``--validate other.csv`` compares the model with
validation data (fit %, residual tests: ``compare.png``). Plots: ``fit.png`` (data vs model,
residuals, residual autocorrelation and input cross-correlation with confidence bands) and
``bode.png`` (Bode with uncertainty bands). ``--greybox CLASS --params p1,p2`` fits parameters of
a block instead, reporting parameters at or near a bound and non-identifiable directions.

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
    p.add_argument("--poles", type=int, default=None, help="number of poles (>= 1)")
    p.add_argument("--zeros", type=int, default=None, help="number of zeros (0 <= zeros <= poles; default 0)")
    p.add_argument("--orders", default=None, metavar="POLES",
                   help="select the order: candidate pole counts, e.g. '1-3' or '1,2,4' (zeros "
                        "0..poles-1 each, or --zeros)")
    p.add_argument("--criterion", choices=("aic", "bic"), default="bic", help="for --orders")
    p.add_argument("--freq", action="store_true",
                   help="the data are a frequency response (f and re/im or mag/phase columns)")
    p.add_argument("--modes", type=int, default=None,
                   help="with --freq: fit a sum of MODES second-order modes instead of --poles/--zeros")
    g = p.add_argument_group("gray-box (parameters of a block instead of a transfer function)")
    g.add_argument("--greybox", default=None, metavar="CLASS",
                   help="block class (e.g. OptoThermalFirstOrder or plants.thermal.OptoThermalLumped)")
    g.add_argument("--params", default=None, help="parameters to estimate, comma-separated")
    g.add_argument("--initial", default=None, metavar="P=V,...", help="start values")
    g.add_argument("--block-input", default=None, help="block input the data's input drives")
    g.add_argument("--block-output", default=None, help="block output the data's output measures")
    g.add_argument("--method", choices=("gauss-newton", "ipopt", "simulate"), default=None,
                   help="default: gauss-newton when the block has a symbolic form, else simulate")
    g.add_argument("--starts", type=int, default=4, help="most starts of the multi-start")
    p.add_argument("--validate", default=None, metavar="CSV",
                   help="validation data (same columns): fit %% and residual tests, compare.png")
    p.add_argument("--delay", nargs="?", const="estimate", default=None, metavar="SECONDS",
                   help="estimate an input delay (no value) or fix it to SECONDS")
    p.add_argument("--max-delay", type=float, default=None, help="largest delay searched [s]")
    p.add_argument("--hold", choices=("zoh", "foh"), default="zoh",
                   help="input between samples: held (zoh) or linear (foh)")
    p.add_argument("--time-col", default=None,
                   help="time column (default t/time or the 1st; with --freq: the frequency column)")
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


def _parse_orders(text):
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = part.split("-", 1)
            out.extend(range(int(lo), int(hi) + 1))
        elif part:
            out.append(int(part))
    if not out or min(out) < 1:
        raise ValueError(text)
    return sorted(set(out))


def _usage(msg) -> int:
    print(f"identify: {msg}", file=sys.stderr)
    return 2


def run(args) -> int:
    """Execute a parsed ``identify`` command; returns the exit code."""
    from .data import read_csv
    from .tfest import select_order, tfest
    path = Path(args.data)
    if not path.is_file():
        return _usage(f"no such file: {path}")
    orders = None
    if args.orders is not None:
        try:
            orders = _parse_orders(args.orders)
        except ValueError:
            return _usage(f"--orders takes pole counts >= 1 like '1-3' or '1,2,4', got {args.orders!r}")
    if args.modes is not None and (not args.freq or args.modes < 1):
        return _usage("--modes K (K >= 1) needs --freq")
    if args.greybox is not None and (args.freq or orders is not None or args.poles is not None):
        return _usage("--greybox fits a block's parameters: it takes no --poles/--orders/--freq")
    if args.greybox is None and args.poles is None and orders is None and args.modes is None:
        return _usage("give --poles N (or --orders, or --freq --modes K)")
    zeros = 0 if args.zeros is None else args.zeros
    if args.poles is not None and (args.poles < 1 or not (0 <= zeros <= args.poles)):
        return _usage(f"need --poles >= 1 and 0 <= --zeros <= --poles (got {args.poles}, {zeros})")
    if not 0.0 < args.confidence < 1.0:
        return _usage(f"--confidence must lie strictly between 0 and 1, got {args.confidence!r}")
    if args.max_delay is not None and not args.max_delay >= 0:
        return _usage(f"--max-delay must be >= 0 seconds, got {args.max_delay!r}")
    delay = args.delay
    if delay is not None and delay != "estimate":
        try:
            delay = float(delay)
        except ValueError:
            return _usage(f"--delay takes no value (estimate) or a number of seconds, got {delay!r}")
        if not delay >= 0:
            return _usage(f"--delay must be >= 0 seconds, got {delay!r}")
    if args.input_col is not None and args.input_col == args.output_col:
        return _usage(f"--input-col and --output-col name the same column {args.input_col!r}")
    try:
        if args.freq:
            from .freq import read_frf_csv
            data = read_frf_csv(path, freq_col=args.time_col)
        else:
            data = read_csv(path, args.time_col, args.input_col, args.output_col, args.experiment_col)
            cols = data[0].meta.get("columns", ())
            if len(set(cols)) < len(cols):
                return _usage(f"{path}: the time, input and output columns must differ, got {cols}")
    except (ValueError, KeyError, OSError) as exc:
        return _usage(f"cannot read {path}: {exc}")
    except Exception as exc:  # pandas parser errors and the like
        return _usage(f"cannot read {path}: {type(exc).__name__}: {exc}")
    if not args.freq and isinstance(delay, float):
        span = max(e.t[-1] - e.t[0] for e in data)
        if delay >= span:
            return _usage(f"--delay {delay:g} s is not shorter than the record ({span:g} s)")
    if not args.freq and args.max_delay is not None:
        span = max(e.t[-1] - e.t[0] for e in data)
        if args.max_delay >= span:
            return _usage(f"--max-delay {args.max_delay:g} s is not shorter than the record ({span:g} s)")
    if args.greybox is not None:
        from .greybox_cli import run_greybox
        if args.starts < 1:
            return _usage(f"--starts must be >= 1, got {args.starts}")
        out = Path(args.out) if args.out else path.with_name(path.stem + "_ident")
        out.mkdir(parents=True, exist_ok=True)
        return run_greybox(args, data, out)
    table = None
    try:
        if args.freq:
            from .freq import tffreq
            if args.modes is not None:
                est = tffreq(data, modes=args.modes, confidence=args.confidence)
            elif orders is not None:
                cands = []
                for n in orders:
                    for m in (range(n) if args.zeros is None else [args.zeros]):
                        if m <= n:
                            cands.append(tffreq(data, n, m, delay=delay, max_delay=args.max_delay,
                                                confidence=args.confidence))
                table = [{"poles": e.n_poles, "zeros": e.n_zeros, "aic": e.aic, "bic": e.bic,
                          "fit": e.fit_percent} for e in cands]
                est = min(cands, key=lambda e: getattr(e, args.criterion))
            else:
                est = tffreq(data, args.poles, zeros, delay=delay, max_delay=args.max_delay,
                             confidence=args.confidence)
        elif orders is not None:
            est, table = select_order(data, poles=orders, zeros=None if args.zeros is None else [args.zeros],
                                      criterion=args.criterion, delay=delay, hold=args.hold,
                                      max_delay=args.max_delay, confidence=args.confidence)
            if est is None:
                raise ValueError("no candidate could be fitted: " + "; ".join(
                    str(r.get("error")) for r in table))
        else:
            est = tfest(data, args.poles, zeros, delay=delay, hold=args.hold,
                        max_delay=args.max_delay, confidence=args.confidence)
    except Exception as exc:
        print(f"identify: fit failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    validation = None
    if args.validate is not None:
        if args.freq:
            return _usage("--validate works with time-domain data (not --freq)")
        try:
            vdata = read_csv(Path(args.validate), args.time_col, args.input_col, args.output_col,
                             args.experiment_col)
        except Exception as exc:
            return _usage(f"cannot read validation data {args.validate}: {exc}")
        validation = est.validate(vdata)
    out = Path(args.out) if args.out else path.with_name(path.stem + "_ident")
    out.mkdir(parents=True, exist_ok=True)
    report = est.report()
    if table is not None:
        report += "\n  order selection (" + args.criterion.upper() + "):\n" + "\n".join(
            f"    poles {r['poles']}, zeros {r['zeros']}: AIC {r['aic']:.2f}, BIC {r['bic']:.2f}, "
            f"fit {r['fit']:.2f} %" for r in table)
    if validation is not None:
        vt = validation["residual_test"]
        report += ("\n  validation on " + str(args.validate) + ": fit "
                   + ", ".join(f"{f:.2f} %" for f in validation["fits"])
                   + f"; residual whiteness p = {vt['whiteness_p']:.3g}, input independence p = "
                   + f"{vt['independence_p']:.3g}")
    (out / "report.txt").write_text(report + "\n")
    model = {"num": est.num.tolist(), "den": est.den.tolist(), "delay": est.delay,
             "hold": est.hold, "params": est.params, "domain": est.domain,
             "stderr": dict(zip(est.names, est.stderr.tolist())),
             "ci": {k: v.tolist() for k, v in zip(est.names, est.ci)},
             "confidence": est.confidence, "fit_percent": est.fit_percent, "fits": est.fits,
             "aic": est.aic, "bic": est.bic, "sigma": est.sigma, "n_samples": est.n_samples,
             "warnings": est.warnings, "data": str(path),
             "modes": [{k: (v if not isinstance(v, complex) else [v.real, v.imag]) for k, v in md.items()}
                       for md in est.modes()]}
    if est.domain == "time":
        model.update(whiteness_p=est.residual_test["whiteness_p"],
                     independence_p=est.residual_test["independence_p"],
                     misalignment_suspected=est.misalignment_suspected)
    if table is not None:
        model["order_selection"] = {"criterion": args.criterion, "candidates": table}
    if validation is not None:
        model["validation"] = {"data": str(args.validate), "fits": validation["fits"],
                               "whiteness_p": validation["residual_test"]["whiteness_p"],
                               "independence_p": validation["residual_test"]["independence_p"]}
    (out / "model.json").write_text(json.dumps(model, indent=2, default=float))
    written = [out / "report.txt", out / "model.json"]
    if not args.no_plot:
        if est.domain == "time":
            est.plot(out / "fit.png")
            written.append(out / "fit.png")
        est.bode_plot(out / "bode.png")
        written.append(out / "bode.png")
        if args.validate is not None:
            est.compare_plot(vdata, out / "compare.png")
            written.append(out / "compare.png")
    if not args.quiet:
        print(report)
        print("wrote " + ", ".join(str(w) for w in written))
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
