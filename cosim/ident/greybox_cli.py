"""The gray-box branch of ``microcosim identify``: ``--greybox CLASS --params p1,p2 [--initial p=v]``
fits parameters of a registered block class to the CSV's input/output columns with
:func:`cosim.ident.greybox.estimate` and writes the report (with the bound and identifiability
flags), ``model.json`` and ``fit.png``."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def resolve_block_class(name: str):
    """A block class by qualified name (``plants.thermal.OptoThermalFirstOrder``) or bare class
    name when unique among the registered block modules; raises KeyError with the candidates."""
    from cosim.registry import block_classes
    classes = block_classes()
    if name in classes:
        return classes[name]
    hits = [k for k in classes if k.rsplit(".", 1)[-1] == name]
    if len(hits) == 1:
        return classes[hits[0]]
    if hits:
        raise KeyError(f"block class {name!r} is ambiguous: {', '.join(hits)}")
    raise KeyError(f"no registered block class {name!r} (e.g. {', '.join(list(classes)[:6])}, ...)")


def _parse_assign(text: str | None) -> dict:
    out = {}
    for part in (text or "").split(","):
        if part.strip():
            k, _, v = part.partition("=")
            if not _:
                raise ValueError(f"expected name=value, got {part!r}")
            out[k.strip()] = float(v)
    return out


def run_greybox(args, exps, out: Path) -> int:
    """Fit, report, write; returns the exit code (2 usage, 1 fit failure, 0 ok)."""
    from .greybox import estimate, symbolic_dynamics
    try:
        cls = resolve_block_class(args.greybox)
    except KeyError as exc:
        print(f"identify: {exc.args[0]}", file=sys.stderr)
        return 2
    try:
        block = cls()
    except TypeError as exc:
        print(f"identify: {cls.__name__} needs constructor arguments ({exc}); use the Python API",
              file=sys.stderr)
        return 2
    params = [p.strip() for p in (args.params or "").split(",") if p.strip()]
    if not params:
        print("identify: --greybox needs --params p1,p2,...", file=sys.stderr)
        return 2
    try:
        initial = _parse_assign(args.initial)
    except ValueError as exc:
        print(f"identify: --initial: {exc}", file=sys.stderr)
        return 2
    output = args.block_output or ("y" if "y" in block.outputs else next(iter(block.outputs)))
    method = args.method or ("gauss-newton" if symbolic_dynamics(block) is not None else "simulate")
    try:
        est = estimate(block, exps, params, initial=initial or None, input=args.block_input,
                       output=output, method=method, confidence=args.confidence,
                       starts=args.starts)
    except ValueError as exc:
        print(f"identify: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - any fit failure is reported as exit 1
        print(f"identify: gray-box fit failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    report = est.report()
    (out / "report.txt").write_text(report + "\n")
    model = {"block": f"{cls.__module__}.{cls.__name__}", "output": output, "method": est.method,
             "params": est.params, "stderr": dict(zip(est.names, est.stderr.tolist())),
             "ci": {k: v.tolist() for k, v in zip(est.names, est.ci)}, "confidence": est.confidence,
             "fit_percent": est.fit_percent, "sigma": est.sigma, "n_samples": est.n_samples,
             "at_bound": est.at_bound, "near_bound": est.near_bound, "rank": est.rank,
             "singular_values": None if est.singular_values is None else est.singular_values.tolist(),
             "weak_directions": est.weak_directions, "flagged": est.flagged, "warnings": est.warnings,
             "starts": [{"cost": c, "theta": th.tolist()} for c, th in est.starts]}
    (out / "model.json").write_text(json.dumps(model, indent=2, default=float))
    written = [out / "report.txt", out / "model.json"]
    if not args.no_plot:
        from matplotlib.figure import Figure
        fig = Figure(figsize=(9, 5), layout="constrained")
        ax = fig.subplots(2, 1)
        for e, yh, r in zip(exps, est.yhat, est.residuals):
            ax[0].plot(e.t, e.y, ".", ms=2, alpha=0.5, label="data")
            ax[0].plot(e.t, yh, "-", lw=1.2, label=f"{cls.__name__} ({est.fit_percent:.1f} %)")
            ax[1].plot(e.t, r, lw=0.6)
        ax[0].set_title(("FLAGGED: " if est.flagged else "") + ", ".join(
            f"{k} = {v:.4g}" for k, v in est.params.items()), fontsize=9)
        ax[0].legend(fontsize=8)
        ax[1].set_ylabel("residual")
        ax[1].set_xlabel("time [s]")
        fig.savefig(out / "fit.png", dpi=110)
        written.append(out / "fit.png")
    if not args.quiet:
        print(report)
        print("wrote " + ", ".join(str(w) for w in written))
    return 0
