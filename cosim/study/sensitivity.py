"""Global sensitivity indices of a study's metrics with SALib.

* Sobol' indices (first order ``S1``, total ``ST``, second order ``S2``) need the Saltelli design
  (``method = "saltelli"``): :func:`sobol_indices`.
* Morris elementary effects (``mu_star``, ``sigma``) need the Morris design
  (``method = "morris"``): :func:`morris_indices`. They are computed in the unit cube of the design,
  i.e. per unit of each parameter's quantile range (for Uniform(lo, hi): per (hi - lo)).

Both come with SALib's bootstrap confidence intervals (``*_conf``, 95 % by default). Variants
that failed make an index undefined (the Saltelli estimator needs every run): such a metric is
reported as skipped with the reason.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError


def _y(frame, metric):
    y = frame[metric].to_numpy(float)
    ok = (frame["status"] == "ok").to_numpy() & np.isfinite(y)
    if not ok.all():
        raise ParameterError(f"metric {metric!r}: {int((~ok).sum())} of {len(y)} variants failed or are "
                             f"not finite; Sobol/Morris estimators need every variant")
    return y


def sobol_indices(design, frame, metric, conf_level=0.95, num_resamples=200, seed=0) -> dict:
    """Sobol' indices of ``metric`` (a column of ``frame``) on a Saltelli ``design``."""
    from SALib.analyze import sobol
    if design.method != "saltelli":
        raise ParameterError(f"Sobol indices need method = 'saltelli', the study used {design.method!r}")
    y = _y(frame, metric)
    if len(y) != design.n_variants:
        raise ParameterError(f"metric {metric!r}: {len(y)} variants, the design has {design.n_variants}")
    si = sobol.analyze(design.problem(), y, calc_second_order=design.second_order, conf_level=conf_level,
                       num_resamples=num_resamples, print_to_console=False, seed=seed)
    out = {"names": list(design.names)}
    for k in ("S1", "S1_conf", "ST", "ST_conf") + (("S2", "S2_conf") if design.second_order else ()):
        out[k] = np.asarray(si[k]).tolist()
    return out


def morris_indices(design, frame, metric, conf_level=0.95, num_resamples=200, seed=0) -> dict:
    """Morris ``mu``, ``mu_star``, ``sigma`` (and ``mu_star_conf``) of ``metric`` on a Morris ``design``."""
    from SALib.analyze import morris
    if design.method != "morris":
        raise ParameterError(f"Morris indices need method = 'morris', the study used {design.method!r}")
    y = _y(frame, metric)
    si = morris.analyze(design.problem(), design.unit(), y, conf_level=conf_level,
                        num_resamples=num_resamples, num_levels=design.morris_levels,
                        print_to_console=False, seed=seed)
    out = {"names": list(design.names)}
    for k in ("mu", "mu_star", "sigma", "mu_star_conf"):
        out[k] = np.asarray(si[k], float).tolist()
    return out


def indices(design, frame, metrics, **kw) -> dict:
    """Indices of every metric the design supports: {metric: {...}} or {metric: {"skipped": why}}."""
    fn = {"saltelli": sobol_indices, "morris": morris_indices}.get(design.method)
    out = {}
    for m in metrics:
        if fn is None:
            out[m] = {"skipped": f"method {design.method!r}: sensitivity indices need method "
                                 f"'saltelli' (Sobol) or 'morris'"}
            continue
        try:
            out[m] = {"method": "sobol" if fn is sobol_indices else "morris", **fn(design, frame, m, **kw)}
        except ParameterError as e:
            out[m] = {"skipped": str(e)}
    return out
