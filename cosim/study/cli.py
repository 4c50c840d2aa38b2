"""``microcosim sweep``: run, resume and report a study.

    microcosim sweep study.toml                         # this machine, chunks of the batch axis
    microcosim sweep study.toml --cluster local:4       # a LocalCluster of 4 worker processes
    microcosim sweep study.toml --scheduler tcp://10.0.0.5:8786   # an existing Dask cluster
    microcosim sweep study.toml --report                # + histograms, scatter plots, Sobol/Morris
    microcosim sweep package.module:make_study --out results/x   # a Python function returning a Study

A rerun with the same ``--out`` computes only the chunks that are missing. Exit codes: 0 done
(failed variants are recorded in the dataset and counted, not fatal), 1 a study or model error,
2 bad usage.
"""

from __future__ import annotations

import json
from pathlib import Path


def load_study(target: str):
    """A Study from a TOML file, or from ``module:attr`` / ``file.py:attr`` (a Study or a function
    returning one)."""
    from .definition import Study, StudyError
    from .metrics import resolve_callable
    if target.endswith(".toml"):
        if not Path(target).exists():
            raise FileNotFoundError(f"no such study file: {target}")
        return Study.from_toml(target)
    obj = resolve_callable(target) if ":" in target else None
    if obj is None:
        raise StudyError(f"{target!r}: give a study.toml file or module:function returning a Study")
    if not isinstance(obj, Study):
        obj = obj()
    if not isinstance(obj, Study):
        raise StudyError(f"{target} gave a {type(obj).__name__}, not a cosim.study.Study")
    return obj


def cmd_sweep(args) -> int:
    from .executor import run_study
    from .report import format_indices, write_report
    study = load_study(args.study)
    if args.n is not None:
        import dataclasses
        study = dataclasses.replace(study, n=args.n)
    out = Path(args.out or Path("results") / "sweep" / (study.name or "study"))
    run = run_study(study, out, cluster=args.cluster, scheduler=args.scheduler, chunk_size=args.chunk_size,
                    progress=False if args.quiet else None, overwrite=args.overwrite)
    summary = run.summary()
    summary["study"] = study.name
    summary["fingerprint"] = run.fingerprint
    if args.report:
        rep = write_report(out)
        summary["report"] = rep["files"]
    for k, v in summary.items():
        print(f"{k}: {v}")
    if args.report:
        print(format_indices(rep["sensitivity"]))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0


def add_parser(subparsers):
    """Register ``microcosim sweep``."""
    p = subparsers.add_parser("sweep", help="run a parameter sweep / Monte Carlo study (resumable; Dask)",
                              description="Run, resume and report a study defined in a TOML file.")
    p.add_argument("study", help="study.toml, or module:function / file.py:function returning a Study")
    p.add_argument("--out", help="dataset directory (default results/sweep/<study name>)")
    p.add_argument("--chunk-size", type=int, help="variants per batched run (default: the study's, else 256)")
    p.add_argument("--n", type=int, help="override the study's sample count n")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--cluster", metavar="local:N", help="start a LocalCluster of N worker processes")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use an existing Dask scheduler")
    p.add_argument("--report", action="store_true", help="write histograms, scatter plots and Sobol/Morris indices")
    p.add_argument("--overwrite", action="store_true", help="discard an existing dataset in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
    return p
