"""``microcosim sweep --report``: histograms, scatter plots and sensitivity indices of a dataset.

Writes into ``OUT/report/``: ``histograms.png`` (one panel per metric), ``scatter_<metric>.png``
(the metric against every parameter column), ``sensitivity.json`` (Sobol or Morris indices,
:mod:`cosim.study.sensitivity`) and ``sensitivity_<metric>.png`` (bar charts with confidence
intervals). Figures are built as ``matplotlib.figure.Figure`` objects (no pyplot state).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from . import storage
from .design import Design
from .params import param_from_dict
from .sensitivity import indices

MAX_PARAMS = 16


def design_of(manifest: dict) -> Design:
    """The study's design, rebuilt from the dataset's manifest (no system needed)."""
    s = manifest["study"]
    params = {k: param_from_dict(k, v) for k, v in s.get("parameters", {}).items()}
    return Design(params, s.get("method", "grid"), s.get("n"), s.get("seed", 0),
                  s.get("second_order", True), s.get("morris_levels", 4))


def metric_columns(frame, design) -> list[str]:
    fixed = {"variant", "seed", "status", "error"} | set(design.names)
    return [c for c in frame.columns if c not in fixed]


def _grid(k):
    cols = min(k, 4)
    return math.ceil(k / cols), cols


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def histograms(frame, metrics, title=""):
    from matplotlib.figure import Figure
    r, c = _grid(len(metrics))
    fig = Figure(figsize=(3.2 * c, 2.6 * r + 0.4), layout="constrained")
    ok = frame["status"] == "ok"
    for i, m in enumerate(metrics):
        ax = fig.add_subplot(r, c, i + 1)
        y = frame.loc[ok, m].to_numpy(float)
        y = y[np.isfinite(y)]
        ax.hist(y, bins=min(50, max(5, int(np.sqrt(max(len(y), 1))))), color="tab:blue", alpha=0.8)
        ax.set_xlabel(m)
        ax.set_ylabel("variants")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: {int(ok.sum())} of {len(frame)} variants ok" if title else
                 f"{int(ok.sum())} of {len(frame)} variants ok")
    return fig


def scatter(frame, metric, params):
    from matplotlib.figure import Figure
    params = params[:MAX_PARAMS]
    r, c = _grid(max(len(params), 1))
    fig = Figure(figsize=(3.2 * c, 2.6 * r + 0.4), layout="constrained")
    ok = (frame["status"] == "ok").to_numpy()
    y = frame[metric].to_numpy(float)
    step = max(1, len(frame) // 20000)              # at most ~20k points per panel
    for i, p in enumerate(params):
        ax = fig.add_subplot(r, c, i + 1)
        x = frame[p].to_numpy(float)
        ax.plot(x[ok][::step], y[ok][::step], ".", ms=2, alpha=0.5)
        if (~ok).any():
            ax.plot(x[~ok], np.full((~ok).sum(), np.nanmin(y[ok]) if ok.any() else 0.0), "rx", ms=4,
                    label="failed")
            ax.legend(fontsize=7)
        ax.set_xlabel(p)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{metric} against the parameters")
    return fig


def bars(metric, si):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(max(4.0, 0.8 * len(si["names"]) + 2), 3.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(si["names"]))
    if si["method"] == "sobol":
        ax.bar(x - 0.2, si["S1"], 0.4, yerr=si["S1_conf"], label="S1 (first order)", capsize=3)
        ax.bar(x + 0.2, si["ST"], 0.4, yerr=si["ST_conf"], label="ST (total)", capsize=3)
        ax.set_ylabel("Sobol index")
    else:
        ax.bar(x, si["mu_star"], 0.6, yerr=si["mu_star_conf"], label="mu* (Morris)", capsize=3)
        ax.set_ylabel("mu* per unit quantile range")
    ax.set_xticks(x, si["names"], rotation=30, ha="right")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title(f"sensitivity of {metric}")
    return fig


def write_report(out, dest=None, dpi=110) -> dict:
    """Write the report of the dataset in ``out``; returns {"files": [...], "sensitivity": {...}}."""
    out = Path(out)
    dest = Path(dest) if dest else out / "report"
    dest.mkdir(parents=True, exist_ok=True)
    man = storage.manifest(out)
    frame = storage.load(out)
    design = design_of(man)
    metrics = metric_columns(frame, design)
    name = man["study"].get("name") or ""
    files = []
    fig = histograms(frame, metrics, name)
    fig.savefig(dest / "histograms.png", dpi=dpi)
    files.append(str(dest / "histograms.png"))
    if design.names:
        for m in metrics:
            p = dest / f"scatter_{_safe(m)}.png"
            scatter(frame, m, design.names).savefig(p, dpi=dpi)
            files.append(str(p))
    complete = len(frame) == man["n_variants"]
    si = indices(design, frame, metrics, seed=int(man["study"].get("seed", 0))) if complete else \
        {m: {"skipped": f"dataset incomplete ({len(frame)} of {man['n_variants']} variants)"} for m in metrics}
    for m, s in si.items():
        if "skipped" not in s:
            p = dest / f"sensitivity_{_safe(m)}.png"
            bars(m, s).savefig(p, dpi=dpi)
            files.append(str(p))
    (dest / "sensitivity.json").write_text(json.dumps(si, indent=1))
    files.append(str(dest / "sensitivity.json"))
    return {"files": files, "sensitivity": si}


def format_indices(si: dict) -> str:
    """A plain-text table of the indices (what the CLI prints)."""
    lines = []
    for m, s in si.items():
        if "skipped" in s:
            lines.append(f"{m}: sensitivity skipped ({s['skipped']})")
            continue
        if s["method"] == "sobol":
            lines.append(f"{m}: Sobol indices (95 % confidence)")
            for i, n in enumerate(s["names"]):
                lines.append(f"  {n:20s} S1 = {s['S1'][i]:+.4f} ± {s['S1_conf'][i]:.4f}   "
                             f"ST = {s['ST'][i]:+.4f} ± {s['ST_conf'][i]:.4f}")
        else:
            lines.append(f"{m}: Morris elementary effects (per unit quantile range)")
            for i, n in enumerate(s["names"]):
                lines.append(f"  {n:20s} mu* = {s['mu_star'][i]:.4g} ± {s['mu_star_conf'][i]:.3g}   "
                             f"mu = {s['mu'][i]:+.4g}   sigma = {s['sigma'][i]:.4g}")
    return "\n".join(lines)
