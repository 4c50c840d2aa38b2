"""``microcosim experiment SYSTEM --drive BLOCK --measure BLK.PORT --signal prbs ...``: run an
identification experiment on a built-in system and write the data set (CSV: t, input, output) for
``microcosim identify``.

Example (the ChevBot actuator, PRBS laser power)::

    microcosim experiment chevbot_1d --drive power --measure actuator.d --signal prbs \\
        --low 0 --high 0.6 --clock 2e-3 --order 7 --duration 0.25 --sample 2e-4 --noise 0.01 \\
        --out chevbot_prbs.csv
    microcosim identify chevbot_prbs.csv --poles 1

Exit codes: 0 ok, 1 the simulation failed, 2 bad usage (unknown system, block or signal).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTION = ("Run an identification experiment on a built-in system: an excitation (PRBS, "
               "Schroeder multisine, chirp or step train) replaces the block that sets one input "
               "(or drives one input port), one signal is recorded; writes t, input, output as CSV.")


def _configure(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("system", help="built-in system name (see `microcosim list`)")
    p.add_argument("--drive", required=True,
                   help="block to replace by the excitation (e.g. power), or an input port blk.port")
    p.add_argument("--measure", required=True, help="signal to record, blk.port (e.g. actuator.d)")
    p.add_argument("--signal", choices=("prbs", "multisine", "chirp", "steps"), default="prbs")
    p.add_argument("--unit", default=None, help="unit of the excitation (default: the driven port's)")
    g = p.add_argument_group("PRBS / random steps")
    g.add_argument("--low", type=float, default=0.0, help="lower level")
    g.add_argument("--high", type=float, default=1.0, help="upper level")
    g.add_argument("--clock", type=float, default=None, help="PRBS bit time [s] (default 0.44/f_max)")
    g.add_argument("--order", type=int, default=None, help="PRBS register length (period 2^order - 1 bits)")
    g.add_argument("--dwell", type=float, default=None, help="step-train dwell time [s]")
    g.add_argument("--seed", type=int, default=1, help="PRBS start state / step-train levels / noise")
    g = p.add_argument_group("multisine / chirp")
    g.add_argument("--f-min", type=float, default=None, help="lowest frequency [Hz]")
    g.add_argument("--f-max", type=float, default=None, help="highest frequency [Hz]")
    g.add_argument("--period", type=float, default=None, help="signal period [s] (default: duration)")
    g.add_argument("--amplitude", type=float, default=1.0, help="peak amplitude about --offset")
    g.add_argument("--offset", type=float, default=0.0)
    g.add_argument("--sweep", choices=("linear", "log"), default="log", help="chirp sweep law")
    p.add_argument("--duration", type=float, required=True, help="experiment length [s]")
    p.add_argument("--sample", type=float, required=True, help="sample period of the data set [s]")
    p.add_argument("--step", type=float, default=None, help="communication step (default: the system's)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="white measurement noise, as a fraction of the output's standard deviation")
    p.add_argument("--input-name", default="u", help="CSV column name of the input")
    p.add_argument("--output-name", default="y", help="CSV column name of the output")
    p.add_argument("--out", required=True, metavar="CSV", help="data set to write")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``experiment`` sub-command to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("experiment", help="run an identification experiment, write CSV data",
                              description=DESCRIPTION)
    _configure(p)
    p.set_defaults(func=run)
    return p


def _usage(msg) -> int:
    print(f"experiment: {msg}", file=sys.stderr)
    return 2


def make_excitation(args, unit: str):
    """The excitation block the arguments describe (raises ExcitationError / ValueError)."""
    from .excitation import PRBS, Chirp, ExcitationError, Multisine, StepTrain
    if args.signal == "prbs":
        if args.clock is None and args.f_max is None:
            raise ExcitationError("PRBS: give --clock (bit time) or --f-max (band edge)")
        clock = args.clock if args.clock is not None else 0.44 / args.f_max
        order = args.order
        if order is None:                   # one period covers the experiment
            order = 4
            while ((1 << order) - 1) * clock < args.duration and order < 24:
                order += 1
        return PRBS(low=args.low, high=args.high, clock=clock, order=order, seed=args.seed, unit=unit)
    if args.signal == "steps":
        if args.dwell is None:
            raise ExcitationError("step train: give --dwell [s]")
        n = max(1, round(args.duration / args.dwell))
        return StepTrain.random(args.low, args.high, args.dwell, n, seed=args.seed, unit=unit)
    if args.f_min is None or args.f_max is None:
        raise ExcitationError(f"{args.signal}: give --f-min and --f-max [Hz]")
    period = args.period or args.duration
    if args.signal == "multisine":
        return Multisine(f_min=args.f_min, f_max=args.f_max, period=period, amplitude=args.amplitude,
                         offset=args.offset, unit=unit, sample=args.sample)
    return Chirp(f0=args.f_min, f1=args.f_max, period=period, amplitude=args.amplitude,
                 offset=args.offset, sweep=args.sweep, unit=unit)


def run(args) -> int:
    from cosim.errors import MicrocosimError
    from cosim.registry import get_system

    from .experiment import run_experiment, write_csv
    if not (args.sample > 0 and args.duration > args.sample):
        return _usage(f"need 0 < --sample < --duration, got {args.sample!r}, {args.duration!r}")
    if args.noise < 0:
        return _usage(f"--noise must be >= 0, got {args.noise!r}")
    try:
        spec = get_system(args.system)
    except KeyError as exc:
        return _usage(str(exc).strip("'\""))
    try:
        diagram = spec.factory()
    except Exception as exc:  # noqa: BLE001 - any factory failure is reported as exit 1
        print(f"experiment: building {args.system} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    unit = args.unit
    if unit is None:
        try:
            if "." in args.drive:
                blk, port = args.drive.split(".", 1)
                unit = diagram.blocks[blk].inputs[port].unit
            else:
                unit = diagram.blocks[args.drive].outputs["y"].unit
        except KeyError:
            return _usage(f"{args.system} has no {'input port' if '.' in args.drive else 'block with output y'} "
                          f"{args.drive!r} (blocks: {', '.join(sorted(diagram.blocks))})")
    mblk, _, mport = args.measure.partition(".")
    if mblk not in diagram.blocks or mport not in diagram.blocks[mblk].outputs:
        return _usage(f"{args.system} has no output {args.measure!r} (blocks: {', '.join(sorted(diagram.blocks))})")
    try:
        exc_block = make_excitation(args, unit)
    except ValueError as exc:
        return _usage(str(exc))
    try:
        exp = run_experiment(diagram, exc_block, drive=args.drive, measure=args.measure,
                             duration=args.duration, sample=args.sample, step=args.step or spec.step,
                             noise=args.noise, seed=args.seed)
    except MicrocosimError as exc:
        print(f"experiment: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    path = write_csv(exp, Path(args.out), args.input_name, args.output_name)
    if not args.quiet:
        print(f"wrote {path}: {exp.n} samples of {args.measure} with a {args.signal} on {args.drive} "
              f"({args.duration:g} s, sample {args.sample:g} s)")
    return 0


def main(argv=None) -> int:
    p = _configure(argparse.ArgumentParser(prog="microcosim experiment", description=DESCRIPTION))
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
