"""Gray-box estimation: fit chosen parameters of any block to recorded input/output data.

Two routes:

* **symbolic** (``method="gauss-newton"`` or ``"ipopt"``): the block provides its dynamics as
  CasADi expressions — a method ``casadi_dynamics()`` returning :class:`SymbolicDynamics`, or an
  adapter registered with :func:`register` (provided here for ``cosim.library.FirstOrder`` and
  ``Integrator``). The fit is **multiple shooting**: the record is
  cut into segments, each segment's start state is a decision variable, the state is carried
  across each sample interval with the input held (RK4 with ``substeps`` sub-steps, one CasADi
  ``mapaccum`` per segment) and continuity between segments is an equality constraint. It is
  solved by constrained Gauss-Newton (SQP with the Gauss-Newton Hessian, Levenberg damping) or by
  IPOPT (``casadi.nlpsol``). Multiple shooting keeps unstable or lightly damped fits from
  diverging from a poor initial guess.
* **simulation** (``method="simulate"``): any block, no symbolic form needed: Levenberg-Marquardt
  with a finite-difference Jacobian where every Jacobian is **one batched** ``cosim.simulate`` run
  (instance 0 nominal, instance i with parameter i perturbed), the input played back exactly by
  :class:`cosim.ident.blocks.Playback`.

Uncertainty: the Gauss-Newton covariance ``sigma^2 (J^T J)^-1``; with multiple shooting the
constrained form (the parameter block of the inverse KKT matrix ``[[J^T J, C^T], [C, 0]]``), which
equals the single-shooting covariance at the solution.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cosim.errors import MicrocosimError

from ._stats import intervals

log = logging.getLogger("microcosim.ident")


# ------------------------------------------------------------------------------ symbolic form
@dataclass
class SymbolicDynamics:
    """x' = ode(x, u, p), y = output(x, u, p) with casadi expressions.

    ``x``: casadi column (nx), ``u``: column (nu), ``p``: dict parameter name -> casadi scalar
    (every float parameter of the block; the estimator decides which are free). ``ode`` returns
    an nx-column, ``output`` a dict output name -> scalar expression. ``x0``: dict parameter-free
    start values (default: the block's state start values).
    """

    states: list
    inputs: list
    ode: Callable
    output: Callable
    outputs: list
    x0: np.ndarray | None = None


_REGISTRY: dict[type, Callable] = {}


def register(block_type: type, factory: Callable) -> None:
    """Register ``factory(block) -> SymbolicDynamics`` for blocks of ``block_type`` (for block
    classes one cannot edit)."""
    _REGISTRY[block_type] = factory


def element_values(block) -> dict:
    """Scalar values of the block's float parameters for a symbolic form: each scalar parameter
    by its name, and each element of an array parameter as ``name_i`` (``i`` the flat, row-major
    index: ``a_max_0``, ``a_max_1``; ``l0_3`` is ``l0[1, 1]`` of a (2, 2) parameter)."""
    out = {}
    for k, v in block.parameters.items():
        if v.type != "float":
            continue
        a = np.asarray(v.start, float)
        if v.shape == ():
            out[k] = float(a)
        else:
            flat = np.broadcast_to(a, v.shape).ravel()
            for i, x in enumerate(flat):
                name = f"{k}_{i}"
                if name not in block.parameters:
                    out[name] = float(x)
    return out


def parameter_declaration(block, name: str):
    """``(declaration, flat index or None)`` of parameter ``name`` or element ``name_i``."""
    known = block.parameters
    if name in known:
        return known[name], None
    base, _, idx = name.rpartition("_")
    if base in known and idx.isdigit() and known[base].shape != () and \
            int(idx) < int(np.prod(known[base].shape)):
        return known[base], int(idx)
    raise KeyError(name)


GROUP_SYMBOLIC = "microcosim.symbolic"
_PLUGINS_LOADED = False


def _load_symbolic_plugins():
    """Modules registered under the ``microcosim.symbolic`` entry point call :func:`register` on
    import (e.g. the physics blocks' forms in ``plants.symbolic``); loaded once, on first need."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    from cosim.registry import load_plugin, plugins
    for ep in plugins(GROUP_SYMBOLIC):
        load_plugin(ep)


def symbolic_dynamics(block) -> SymbolicDynamics | None:
    """The block's symbolic form: its ``casadi_dynamics()`` method, else a registered adapter
    (after loading the ``microcosim.symbolic`` plug-ins), else None."""
    fn = getattr(block, "casadi_dynamics", None)
    if callable(fn):
        return fn()
    for attempt in range(2):
        for klass in type(block).__mro__:
            if klass in _REGISTRY:
                return _REGISTRY[klass](block)
        if attempt == 0:
            _load_symbolic_plugins()
    return None


def _first_order(block):
    return SymbolicDynamics(states=["x"], inputs=["u"],
                            ode=lambda x, u, p: (p["K"] * u[0] - x[0]) / p["tau"],
                            output=lambda x, u, p: {"y": x[0]}, outputs=["y"],
                            x0=np.array([float(block.variables["x"].start)]))


def _integrator(block):
    return SymbolicDynamics(states=["x"], inputs=["u"], ode=lambda x, u, p: u[0],
                            output=lambda x, u, p: {"y": x[0]}, outputs=["y"],
                            x0=np.array([float(block.variables["x"].start)]))


def _register_library():
    from cosim.library import FirstOrder, Integrator
    register(FirstOrder, _first_order)
    register(Integrator, _integrator)


_register_library()


# ------------------------------------------------------------------------------ result
@dataclass
class GreyboxEstimate:
    """Estimated parameters with their uncertainty and the diagnostics that say when not to trust
    them.

    ``bounds``: (lo, hi) per parameter as the estimator used them (block min/max and the caller's
    bounds). ``at_bound``: name -> ``"lower"``/``"upper"`` for parameters that ended on a bound
    (their interval is not a sampling interval: the optimum is the constraint, not the data).
    ``near_bound``: names whose interval reaches a bound. ``singular_values``: of the Jacobian in
    relative parameters (columns scaled by |theta|), largest first; ``rank``: the number above
    ``rank_tol`` times the largest; ``weak_directions``: for each singular value below
    ``weak_tol`` of the largest, the combination of relative changes ``d theta_i / theta_i`` that
    leaves the output (nearly) unchanged. ``starts``: (cost, theta) of every start of a
    multi-start; ``warnings``: every diagnostic as text (empty: nothing to flag).
    """

    names: list
    theta: np.ndarray
    cov: np.ndarray
    stderr: np.ndarray
    ci: np.ndarray
    confidence: float
    sigma: float
    fit_percent: float
    yhat: list
    residuals: list
    n_samples: int
    method: str
    iterations: int
    x0: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    cost: float = float("nan")
    bounds: np.ndarray | None = None
    at_bound: dict = field(default_factory=dict)
    near_bound: list = field(default_factory=list)
    singular_values: np.ndarray | None = None
    rank: int | None = None
    weak_directions: list = field(default_factory=list)
    starts: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    @property
    def params(self) -> dict:
        return dict(zip(self.names, map(float, self.theta)))

    @property
    def flagged(self) -> bool:
        """True when a parameter is at or near a bound, a direction is not identifiable, or the
        starts disagreed: the intervals alone do not describe the uncertainty."""
        return bool(self.warnings)

    @property
    def identifiable(self) -> bool:
        return self.rank is None or self.rank == len(self.names)

    def report(self) -> str:
        lines = [f"Gray-box estimate ({self.method}, {self.iterations} iterations, N = {self.n_samples}"
                 + (f", best of {len(self.starts)} starts" if len(self.starts) > 1 else "") + ")",
                 f"  {'parameter':>12s} {'value':>14s} {'std err':>12s} "
                 f"{'%.0f%% CI' % (100 * self.confidence):>30s}  flag"]
        for nm, v, s, (lo, hi) in zip(self.names, self.theta, self.stderr, self.ci):
            flag = (f"AT {self.at_bound[nm].upper()} BOUND" if nm in self.at_bound
                    else "near bound" if nm in self.near_bound else "")
            lines.append(f"  {nm:>12s} {v:14.6g} {s:12.4g}   [{lo:13.6g}, {hi:13.6g}]  {flag}")
        lines.append(f"  fit (NRMSE) = {self.fit_percent:.2f} %, noise std = {self.sigma:.4g}")
        if self.singular_values is not None:
            sv = self.singular_values
            lines.append(f"  Jacobian rank {self.rank} of {len(self.names)}, relative singular values "
                         + ", ".join(f"{x / sv[0]:.3g}" if sv[0] > 0 else "0" for x in sv))
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        return "\n".join(lines)


def _experiments(data):
    """List of (t, U (N, nu), y (N,)) from (t, u, y), Experiment, dict, or a list of them."""
    def one(d):
        if hasattr(d, "t") and hasattr(d, "u") and hasattr(d, "y"):
            t, u, y = d.t, d.u, d.y
        elif isinstance(d, dict) or hasattr(d, "columns"):
            t, u, y = d["t"], d["u"], d["y"]
        else:
            t, u, y = d
        t = np.asarray(t, float).ravel()
        U = np.asarray(u, float)
        U = U.reshape(t.size, -1)
        y = np.asarray(y, float).ravel()
        if y.size != t.size:
            raise ValueError(f"greybox: t has {t.size} samples, y has {y.size}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("greybox: timestamps must increase strictly")
        return t, U, y
    if isinstance(data, list):
        return [one(d) for d in data]
    return [one(data)]


def _finish(names, theta, J, r, nparam_total, confidence, yhat, ys, method, iters, x0=None,
            cov_override=None, info=None):
    N = r.size
    dof = max(N - nparam_total, 1)
    s2 = float(r @ r) / dof
    if cov_override is not None:
        cov = s2 * cov_override
    else:
        # column-scaled (relative parameters): parameters of very different magnitude (K ~ 1e-15,
        # tau ~ 1e-3) would otherwise lose the small direction in the pseudo-inverse's cut-off
        th = np.asarray(theta, float)
        col = np.where(np.abs(th) > 0, np.abs(th), 1.0)
        Js = J * col[None, :]
        with np.errstate(over="ignore", invalid="ignore"):
            cov = s2 * np.linalg.pinv(Js.T @ Js) * np.outer(col, col)
    stderr, ci = intervals(theta, cov, dof, confidence)
    yall = np.concatenate(ys)
    yb = np.concatenate([y - y.mean() for y in ys])
    fit = float(100 * (1 - np.linalg.norm(r) / np.linalg.norm(yb))) if np.any(yb) else float("nan")
    res = [y - yh for y, yh in zip(ys, yhat)]
    return GreyboxEstimate(names=list(names), theta=np.asarray(theta, float), cov=cov, stderr=stderr,
                           ci=ci, confidence=confidence, sigma=math.sqrt(s2), fit_percent=fit,
                           yhat=yhat, residuals=res, n_samples=int(yall.size), method=method,
                           iterations=iters, x0=x0, info=info or {}, cost=0.5 * float(r @ r))


def _bounds_of(block, params, bounds):
    """(npar, 2) array of [lo, hi]: the block's declared min/max intersected with ``bounds``."""
    B = np.array([[-np.inf, np.inf]] * len(params), float)
    for i, p in enumerate(params):
        v, _ = parameter_declaration(block, p)
        if v.min is not None:
            B[i, 0] = float(v.min)
        if v.max is not None:
            B[i, 1] = float(v.max)
        lo, hi = (bounds or {}).get(p, (None, None))
        if lo is not None:
            B[i, 0] = max(B[i, 0], float(lo))
        if hi is not None:
            B[i, 1] = min(B[i, 1], float(hi))
        if not B[i, 0] < B[i, 1]:
            raise ValueError(f"greybox: parameter {p!r} of {block.type_name} has an empty range "
                             f"[{B[i, 0]}, {B[i, 1]}]")
    return B


def _log_param(B, init):
    """Parameters estimated in log(theta): lower bound >= 0 and a positive start. The optimizer
    then never leaves the positive range, and the steps are relative to each parameter."""
    return np.array([B[i, 0] >= 0 and init[i] > 0 for i in range(len(init))])


def diagnose(est: GreyboxEstimate, J_theta: np.ndarray | None, B: np.ndarray, typical: np.ndarray,
             *, bound_tol: float = 1e-4, rank_tol: float = 1e-7, weak_tol: float = 1e-3) -> GreyboxEstimate:
    """Fill the bound and identifiability diagnostics of ``est`` (in place; also returned).

    ``J_theta``: the output Jacobian with respect to the physical parameters at the estimate;
    ``B``: (npar, 2) bounds; ``typical``: a magnitude per parameter (its start value) that sets
    the "at a bound" tolerance ``bound_tol * typical`` (and the column scale for a zero value).
    Parameters taking part in a non-identifiable direction (singular value below ``rank_tol`` of
    the largest) get an infinite standard error and their bounds as interval: the data do not
    determine them, whatever the pseudo-inverse would say.
    """
    th = est.theta
    est.bounds = B
    unresolved = set()
    if J_theta is not None and J_theta.size and np.all(np.isfinite(J_theta)):
        col = np.where(np.abs(th) > 0, np.abs(th), np.abs(typical) + (typical == 0))
        Js = J_theta * col[None, :]
        _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
        est.singular_values = sv
        est.rank = int(np.sum(sv > rank_tol * sv[0])) if sv[0] > 0 else 0
        for k in range(sv.size):
            rel = float(sv[k] / sv[0]) if sv[0] > 0 else 0.0
            if rel < weak_tol:
                v = Vt[k] / np.max(np.abs(Vt[k]))
                comb = {nm: float(c) for nm, c in zip(est.names, v) if abs(c) > 1e-3}
                est.weak_directions.append({"singular_value": rel, "relative_direction": comb})
                txt = " ".join(f"{c:+.3g} d{nm}/{nm}" for nm, c in comb.items())
                none = rel <= rank_tol
                if none:
                    unresolved.update(nm for nm, c in comb.items() if abs(c) > 0.1)
                est.warnings.append(f"{'not identifiable' if none else 'weakly identifiable'} direction "
                                    f"(relative singular value {rel:.2g}): changing the parameters along "
                                    f"{txt} leaves the output (nearly) unchanged")
    for nm in sorted(unresolved, key=est.names.index):
        i = est.names.index(nm)
        est.stderr[i] = np.inf
        est.cov[i, :] = est.cov[:, i] = np.nan
        est.cov[i, i] = np.inf
        est.ci[i] = B[i]
    span = np.where(np.isfinite(B[:, 1] - B[:, 0]), B[:, 1] - B[:, 0], np.inf)
    tol = bound_tol * np.minimum(np.maximum(np.abs(typical), np.abs(th)), span)
    for i, nm in enumerate(est.names):
        lo, hi = B[i]
        if np.isfinite(lo) and th[i] - lo <= tol[i]:
            est.at_bound[nm] = "lower"
        elif np.isfinite(hi) and hi - th[i] <= tol[i]:
            est.at_bound[nm] = "upper"
        elif nm not in unresolved and (est.ci[i, 0] < lo or est.ci[i, 1] > hi):
            est.near_bound.append(nm)
    for nm, side in est.at_bound.items():
        i = est.names.index(nm)
        b = B[i, 0 if side == "lower" else 1]
        outside = th[i] < b - tol[i] if side == "lower" else th[i] > b + tol[i]
        where = f"{'below' if side == 'lower' else 'above'} its {side} bound" if outside else f"at its {side} bound"
        est.warnings.append(f"{nm} = {th[i]:.6g} is {where} {b:.6g}: the data do not determine it "
                            f"there (interval not valid; try other starts, a wider bound, or fix it)")
    for nm in est.near_bound:
        i = est.names.index(nm)
        est.warnings.append(f"the {100 * est.confidence:.0f}% interval of {nm} [{est.ci[i, 0]:.6g}, "
                            f"{est.ci[i, 1]:.6g}] reaches its bounds [{B[i, 0]:.6g}, {B[i, 1]:.6g}]")
    return est


def _start_points(init, B, logp, starts, spread, rng):
    """``starts`` start vectors: the given one, then random ones (log-uniform over ``spread``
    decades around it for positive parameters, +-50 % or inside the bounds for the others)."""
    out = [np.asarray(init, float)]
    for _ in range(starts - 1):
        th = np.empty_like(out[0])
        for i, v in enumerate(out[0]):
            if logp[i]:
                th[i] = v * 10.0 ** rng.uniform(-spread, spread)
            else:
                th[i] = v + (abs(v) if v != 0 else 1.0) * rng.uniform(-0.5, 0.5)
            lo, hi = B[i]
            th[i] = min(max(th[i], lo + 1e-3 * (abs(v) or 1.0) if np.isfinite(lo) else th[i]),
                        hi - 1e-3 * (abs(v) or 1.0) if np.isfinite(hi) else th[i])
        out.append(th)
    return out


def _copy_for_diagnosis(est):
    import copy
    c = copy.copy(est)
    c.stderr, c.ci, c.cov = est.stderr.copy(), est.ci.copy(), est.cov.copy()
    c.at_bound, c.near_bound, c.weak_directions, c.warnings = {}, [], [], []
    return c


# ------------------------------------------------------------------------------ entry point
def estimate(block, data, params, *, initial: dict | None = None, values: dict | None = None,
             input: str | list | None = None, output: str = "y", method: str = "gauss-newton",
             x0=None, estimate_x0: bool = False, segment: int = 50, substeps: int = 2,
             bounds: dict | None = None, confidence: float = 0.95, max_iter: int = 50,
             tol: float = 1e-10, step: float | None = None, rel_step: float = 1e-6,
             starts: int = 4, spread: float = 1.0, seed: int = 0, restart: str = "auto",
             form: SymbolicDynamics | None = None, verbose: bool = False) -> GreyboxEstimate:
    """Estimate parameters ``params`` (names) of ``block`` from ``data`` (``(t, u, y)`` with the
    input held between samples, an Experiment, or a list of them: several experiments).

    ``initial``: starting values (default: the block's parameter values, with ``values``);
    ``values``: fixed values of the other parameters; ``input``: the block input(s) the data's
    ``u`` drives (default: its single input); ``output``: the measured output.
    ``method``: ``"gauss-newton"`` / ``"ipopt"`` (symbolic multiple shooting, needs a symbolic
    form: exact derivatives) or ``"simulate"`` (any block: bounded trust-region least squares with
    a finite-difference Jacobian, one batched ``cosim.simulate`` run per Jacobian).
    ``segment``: samples per shooting segment; ``substeps``: RK4 sub-steps per sample interval.
    ``form``: the symbolic form to fit (default: the block's own, :func:`symbolic_dynamics`),
    e.g. a smoothed form built with a chosen smoothing width (``plants.symbolic``). On the
    symbolic routes an element of an array parameter is named ``name_i`` (flat index, see
    :func:`element_values`), so ``params=["a_max_0"]`` frees one axis' limit.
    ``x0``: initial state (default the block's start values); ``estimate_x0`` frees it per
    experiment (symbolic routes; ``result.x0`` is the first experiment's, all are in
    ``result.info["x0_per_experiment"]``).

    Bounds: ``bounds`` (name -> (lo, hi), None for open) intersected with the block's declared
    min/max. Parameters with a lower bound >= 0 and a positive start are estimated as
    log(theta) (all routes), so they stay positive and their steps scale with them; other
    bounds are enforced by the optimizer (``scipy.optimize.least_squares`` bounds in the
    simulation route, IPOPT bounds). Finite-difference steps are ``rel_step`` relative to each
    parameter (in log(theta) or in theta / |start|).

    ``starts``: the most starts (the given one, then ``starts - 1`` random ones drawn with
    ``seed``, log-uniform within ``spread`` decades of it for positive parameters); with
    ``restart="auto"`` the random starts run only when the first fit is flagged (a bound, a
    non-identifiable direction) or explains less than half the output variation (fit < 50 %);
    ``restart="always"`` runs them all. The lowest cost wins; all are in ``result.starts``. The result flags
    (``result.warnings``,
    ``result.flagged``, and the report) parameters at or near a bound, non-identifiable
    directions (rank of the Jacobian in relative parameters) and starts that reached a better
    fit elsewhere than most.
    """
    params = list(params)
    if not params:
        raise ValueError("greybox.estimate: give at least one parameter name to estimate")
    if method not in ("gauss-newton", "ipopt", "simulate"):
        raise ValueError(f"method must be 'gauss-newton', 'ipopt' or 'simulate', got {method!r}")
    known = block.parameters
    symbolic = method in ("gauss-newton", "ipopt")
    vals = {k: float(np.asarray(v.start, float)) for k, v in known.items() if v.type == "float"
            and v.shape == ()}
    if symbolic:
        vals = element_values(block)
    for p in params:
        if p not in vals:
            raise ValueError(f"greybox.estimate: block {block.type_name} has no parameter {p!r} to "
                             f"estimate (scalar float parameters, and on the symbolic routes an array "
                             f"parameter's element name_i; it has {sorted(known)})")
    if int(starts) < 1:
        raise ValueError(f"greybox.estimate: starts must be >= 1, got {starts!r}")
    vals.update(values or {})
    init = {p: float(vals[p]) for p in params}
    init.update(initial or {})
    B = _bounds_of(block, params, bounds)
    th_init = np.array([init[p] for p in params], float)
    for i, p in enumerate(params):
        if not B[i, 0] <= th_init[i] <= B[i, 1]:
            raise ValueError(f"greybox.estimate: start {p} = {th_init[i]!r} is outside its bounds "
                             f"[{B[i, 0]}, {B[i, 1]}] (block {block.type_name})")
    logp = _log_param(B, th_init)
    exps = _experiments(data)
    if symbolic:
        sym = form if form is not None else symbolic_dynamics(block)
        if sym is None:
            raise ValueError(f"block {block.type_name} has no symbolic form (no casadi_dynamics() "
                             f"and no registered adapter): use method='simulate'")

        def fit(th0):
            return _shooting(sym, exps, params, dict(zip(params, th0)), vals, output, method, x0,
                             estimate_x0, segment, substeps, B, logp, confidence, max_iter, tol,
                             verbose)
    else:
        runner = _SimRunner(block, exps, params, vals, input, output, step)

        def fit(th0):
            return _by_simulation(runner, exps, params, th0, B, logp, confidence, max_iter, tol,
                                  rel_step, verbose)

    if restart not in ("auto", "always"):
        raise ValueError(f"greybox.estimate: restart must be 'auto' or 'always', got {restart!r}")
    rng = np.random.default_rng(seed)
    results = []
    for k, th0 in enumerate(_start_points(th_init, B, logp, int(starts), spread, rng)):
        if k == 1 and restart == "auto":
            first = results[0] if results else None
            if first is not None:
                probe = diagnose(_copy_for_diagnosis(first), first.info.get("_J_theta"), B,
                                 np.abs(th_init))
                if not probe.flagged and first.fit_percent >= 50.0:
                    break
        try:
            results.append(fit(th0))
        except (np.linalg.LinAlgError, FloatingPointError, RuntimeError) as exc:
            log.warning("greybox: start %s failed: %s", dict(zip(params, th0)), exc)
    if not results:
        raise RuntimeError(f"greybox.estimate: every start failed for {block.type_name}")
    costs = np.array([r.cost if np.isfinite(r.cost) else np.inf for r in results])
    best = results[int(np.argmin(costs))]
    best.starts = [(float(r.cost), r.theta.copy()) for r in results]
    # starts that ended in a clearly worse local minimum are reported (the best one is kept)
    worse = [r for r in results if r.cost > best.cost * (1 + 1e-6) + 1e-300
             and np.any(np.abs(r.theta - best.theta) > 3 * np.maximum(best.stderr, 1e-300))]
    best.info["starts_at_best"] = len(results) - len(worse)
    if len(results) > 1 and len(worse) > 0:
        log.info("greybox: %d of %d starts ended in a worse local minimum", len(worse), len(results))
    J = best.info.pop("_J_theta", None)
    diagnose(best, J, B, np.abs(th_init))
    for w in best.warnings:
        log.warning("greybox (%s): %s", block.type_name, w)
    return best


# ------------------------------------------------------------------------------ multiple shooting
def _shooting(sym, exps, params, init, vals, output, method, x0, estimate_x0, segment, substeps,
              B, logp, confidence, max_iter, tol, verbose):
    import casadi as ca
    nx, nu = len(sym.states), len(sym.inputs)
    npar = len(params)
    scale = np.array([abs(init[p]) if init[p] != 0 else 1.0 for p in params])
    ths = ca.SX.sym("th", npar)       # free parameters: log(theta/scale) or theta/scale
    pdict = {k: ca.SX(v) for k, v in vals.items()}
    for i, p in enumerate(params):
        pdict[p] = scale[i] * (ca.exp(ths[i]) if logp[i] else ths[i])
    th_start = np.array([0.0 if logp[i] else init[p] / scale[i] for i, p in enumerate(params)])
    xs = ca.SX.sym("x", nx)
    us = ca.SX.sym("u", nu)
    hs = ca.SX.sym("h")
    f = lambda x, u: ca.vertcat(sym.ode(x, u, pdict))
    out = sym.output(xs, us, pdict)
    if output not in out:
        raise ValueError(f"greybox: symbolic form has no output {output!r} (has {sorted(out)})")
    g_fun = ca.Function("g", [xs, us, ths], [out[output]])
    # one sample interval with the input held: RK4 with substeps
    x = xs
    dt = hs / substeps
    for _ in range(substeps):
        k1 = f(x, us)
        k2 = f(x + dt / 2 * k1, us)
        k3 = f(x + dt / 2 * k2, us)
        k4 = f(x + dt * k3, us)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.Function("F", [xs, ca.vertcat(us, hs), ths], [x])
    x0_default = np.zeros(nx) if sym.x0 is None else np.asarray(sym.x0, float)
    x0v = x0_default if x0 is None else np.asarray(x0, float).ravel()

    # one CasADi function per segment length (SX inside), called from an MX graph of segments
    seg_cache = {}

    def seg(L, with_end):
        key = (L, with_end)
        if key not in seg_cache:
            x0s = ca.SX.sym("x0", nx)
            UHs = ca.SX.sym("UH", nu + 1, L)
            Uos = ca.SX.sym("Uo", nu, L + with_end)
            Xseg = F.mapaccum(L)(x0s, UHs, ths)
            Xall = ca.horzcat(x0s, Xseg)
            Xo = Xall if with_end else Xall[:, :L]
            Y = g_fun.map(L + with_end)(Xo, Uos, ths)
            seg_cache[key] = ca.Function(f"seg{L}", [x0s, UHs, Uos, ths], [Y.T, Xseg[:, -1]])
        return seg_cache[key]

    # decision variables: scaled params, then per experiment the start state of each segment
    ysc = float(np.sqrt(np.mean(np.concatenate([e[2] for e in exps]) ** 2))) or 1.0
    thm = ca.MX.sym("th", npar)
    W = [thm]
    w0 = [th_start]
    resid, cons = [], []
    layout = []
    xscales = []
    for (t, U, y) in exps:
        N = t.size
        h = np.diff(t)
        starts = list(range(0, N - 1, segment))
        S = len(starts)
        # initial node guess: simulate with the initial parameters; the nodes are scaled by each
        # state's magnitude along it (a displacement of 1e-7 m next to a speed of 1 m/s)
        Xsim = np.array(F.mapaccum(N - 1)(x0v, np.vstack([U[:-1].T, h[None]]), th_start))
        Xsim = np.column_stack((x0v, Xsim))
        xsc = np.max(np.abs(Xsim), axis=1)
        xsc = np.where(np.isfinite(xsc) & (xsc > 0), xsc, 1.0)
        xscales.append(xsc)
        XS = ca.DM(xsc)
        Xz = ca.MX.sym("X", nx, S)
        W.append(ca.vec(Xz))
        Xn = ca.repmat(XS, 1, S) * Xz
        w0.append((Xsim[:, starts] / xsc[:, None]).T.ravel())
        preds = []
        for j, k0 in enumerate(starts):
            k1 = min(k0 + segment, N - 1)
            L = k1 - k0
            last = k1 == N - 1
            UH = ca.DM(np.vstack([U[k0:k1].T, h[k0:k1][None]]))
            Uo = ca.DM((U[k0:k1 + 1] if last else U[k0:k1]).T)
            Y, xend = seg(L, int(last))(Xn[:, j], UH, Uo, thm)
            preds.append(Y)
            if j + 1 < S:
                cons.append((xend - Xn[:, j + 1]) / XS)
        if not estimate_x0:
            cons.append((Xn[:, 0] - x0v) / XS)
        pred = ca.vertcat(*preds)
        resid.append((pred - ca.DM(y)) / ysc)
        layout.append(N)
    w = ca.vertcat(*W)
    r = ca.vertcat(*resid)
    c = ca.vertcat(*cons) if cons else ca.MX(0, 1)
    w0 = np.concatenate(w0)
    rf = ca.Function("r", [w], [r, ca.jacobian(r, w)])
    cf = ca.Function("c", [w], [c, ca.jacobian(c, w)])
    nw, nc = w0.size, c.shape[0]
    iters = 0
    if method == "ipopt":
        lbx = -np.inf * np.ones(nw)
        ubx = np.inf * np.ones(nw)
        for i in range(npar):
            lo, hi = B[i]
            if logp[i]:
                lbx[i] = math.log(lo / scale[i]) if lo > 0 else -np.inf
                ubx[i] = math.log(hi / scale[i]) if np.isfinite(hi) else np.inf
            else:
                lbx[i], ubx[i] = lo / scale[i], hi / scale[i]
        nlp = {"x": w, "f": 0.5 * ca.dot(r, r), "g": c}
        opts = {"ipopt.print_level": 5 if verbose else 0, "print_time": False, "ipopt.tol": 1e-12,
                "ipopt.max_iter": max(max_iter, 100)}
        solver = ca.nlpsol("solver", "ipopt", nlp, opts)
        sol = solver(x0=w0, lbg=0, ubg=0, lbx=lbx, ubx=ubx)
        wk = np.array(sol["x"]).ravel()
        iters = int(solver.stats().get("iter_count", 0))
    else:
        wk = w0.copy()
        mu = 1e-8
        rk, Jk = (np.array(a) for a in rf(wk))
        rk = rk.ravel()
        ck, Ck = (np.array(a) for a in cf(wk))
        ck = ck.ravel()
        rho = 10.0

        def merit(rv, cv):
            return 0.5 * rv @ rv + rho * np.sum(np.abs(cv))

        for iters in range(1, max_iter + 1):
            H = Jk.T @ Jk
            g = Jk.T @ rk
            K = np.zeros((nw + nc, nw + nc))
            K[:nw, :nw] = H + mu * np.diag(np.maximum(np.diag(H), 1e-12))
            K[:nw, nw:] = Ck.T
            K[nw:, :nw] = Ck
            try:
                sol = np.linalg.solve(K, -np.concatenate((g, ck)))
            except np.linalg.LinAlgError:
                sol = np.linalg.lstsq(K, -np.concatenate((g, ck)), rcond=None)[0]
            dw = sol[:nw]
            lam = sol[nw:]
            rho = max(rho, 1.1 * float(np.max(np.abs(lam))) if lam.size else rho)
            m0 = merit(rk, ck)
            alpha, accepted = 1.0, False
            while alpha > 1e-6:
                wt = wk + alpha * dw
                rt, Jt = (np.array(a) for a in rf(wt))
                ct, Ct = (np.array(a) for a in cf(wt))
                rt, ct = rt.ravel(), ct.ravel()
                if np.all(np.isfinite(rt)) and merit(rt, ct) < m0:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                mu = mu * 10 if mu < 1e6 else mu
                if mu >= 1e6:
                    break
                continue
            step_small = np.max(np.abs(alpha * dw)) < tol * (1 + np.max(np.abs(wk)))
            wk, rk, Jk, ck, Ck = wt, rt, Jt, ct, Ct
            mu = max(mu / 10, 1e-12)
            if verbose:
                log.info("GN %d: cost %.6g, |c| %.2e", iters, 0.5 * rk @ rk, np.max(np.abs(ck)) if ck.size else 0.0)
            if step_small and (ck.size == 0 or np.max(np.abs(ck)) < 1e-9):
                break
    rk, Jk = (np.array(a) for a in rf(wk))
    rk = rk.ravel()
    ck, Ck = (np.array(a) for a in cf(wk))
    # constrained Gauss-Newton covariance of the decision variables (scaled residuals)
    K = np.zeros((nw + nc, nw + nc))
    K[:nw, :nw] = Jk.T @ Jk
    K[:nw, nw:] = Ck.T
    K[nw:, :nw] = Ck
    Kinv = np.linalg.pinv(K)
    zk = wk[:npar]
    theta = scale * np.where(logp, np.exp(np.where(logp, zk, 0.0)), zk)
    dth_dz = np.where(logp, theta, scale)           # delta method z -> theta
    cov_w = Kinv[:npar, :npar] * np.outer(dth_dz, dth_dz)
    # predictions in physical units
    yhat, ys = [], []
    r0 = 0
    for (t, U, y), N in zip(exps, layout):
        yhat.append(y + rk[r0:r0 + N] * ysc)
        ys.append(y)
        r0 += N
    r_phys = rk * ysc
    n_free = npar + (nx * len(exps) if estimate_x0 else 0)
    # _finish scales by the physical noise variance; the KKT matrix used residuals / ysc
    est = _finish(params, theta, None, r_phys, n_free, confidence, yhat, ys,
                  f"multiple shooting, {'IPOPT' if method == 'ipopt' else 'Gauss-Newton'}", iters,
                  cov_override=cov_w / ysc ** 2, info={"segments": segment, "substeps": substeps})
    # exact single-shooting output Jacobian at the estimate, for the identifiability diagnosis
    thj = ca.MX.sym("thj", npar)
    Jblocks = []
    off = npar
    for (t, U, y), xsc in zip(exps, xscales):
        N = t.size
        xs0 = wk[off:off + nx] * xsc if estimate_x0 else x0v
        off += nx * len(range(0, N - 1, segment))
        UH = ca.DM(np.vstack([U[:-1].T, np.diff(t)[None]]))
        X = ca.horzcat(ca.DM(xs0), F.mapaccum(N - 1)(ca.DM(xs0), UH, thj))
        Y = g_fun.map(N)(X, ca.DM(U.T), thj)
        Jblocks.append(ca.Function("jy", [thj], [ca.jacobian(ca.vec(Y), thj)]))
    try:
        Jz = np.vstack([np.array(f(zk)) for f in Jblocks])
        with np.errstate(all="ignore"):
            est.info["_J_theta"] = Jz / dth_dz[None, :]
    except RuntimeError as exc:                  # e.g. a single-shooting blow-up
        log.info("greybox: no single-shooting Jacobian for the diagnosis: %s", exc)
    if estimate_x0:
        # the first shooting node of each experiment is its start state
        firsts, off = [], npar
        for (t, U, y) in exps:
            firsts.append(wk[off:off + nx] * xscales[len(firsts)])
            off += nx * len(range(0, t.size - 1, segment))
        est.x0 = firsts[0]
        est.info["x0_per_experiment"] = firsts
    return est


# ------------------------------------------------------------------------------ simulation route
class _SimRunner:
    """Outputs of ``block`` at the sample times for a batch of parameter vectors: one batched
    ``cosim.simulate`` per experiment (instance i = row i), the input played back exactly."""

    def __init__(self, block, exps, params, vals, input, output, step):
        from cosim import DiagramBuilder
        from .blocks import Playback
        inputs = [input] if isinstance(input, str) else (list(input) if input else None)
        if inputs is None:
            req = list(block.inputs)
            if len(req) != 1:
                raise ValueError(f"greybox: block {block.type_name} has inputs {req}: say which one the "
                                 f"data drives with input=...")
            inputs = req
        for name in inputs:
            if name not in block.inputs:
                raise ValueError(f"greybox: block {block.type_name} has no input {name!r}")
        if output not in block.outputs:
            raise ValueError(f"greybox: block {block.type_name} has no output {output!r}")
        self.params, self.output, self.step = params, output, step
        self.fixed = {f"plant.{k}": v for k, v in vals.items() if k not in params}
        self.diagrams = []
        for (t, U, y) in exps:
            b = DiagramBuilder("greybox")
            b.add("plant", block)
            for j, name in enumerate(inputs):
                b.add(f"src{j}", Playback(t, U[:, j], unit=block.inputs[name].unit))
                b.connect(f"src{j}.y", f"plant.{name}")
            self.diagrams.append(b.build())
        self.exps = exps
        self.runs = 0

    def __call__(self, theta_batch):
        from cosim import simulate
        nb = theta_batch.shape[0]
        outs = []
        for d, (t, U, y) in zip(self.diagrams, self.exps):
            h = self.step or float(np.min(np.diff(t)))
            vv = dict(self.fixed)
            for i, p in enumerate(self.params):
                vv[f"plant.{p}"] = theta_batch[:, i].copy() if nb > 1 else float(theta_batch[0, i])
            res = simulate(d, float(t[-1]), t0=float(t[0]), step=h, n=nb, values=vv,
                           record=[f"plant.{self.output}"], interval=h, progress=False)
            Y = res.batched(f"plant.{self.output}").reshape(res.time.size, nb)
            if res.time.size == t.size and np.allclose(res.time, t, rtol=0, atol=1e-9 * h):
                outs.append(Y)
            else:
                outs.append(np.column_stack([np.interp(t, res.time, Y[:, i]) for i in range(nb)]))
        self.runs += 1
        return np.vstack(outs)                         # (Ntot, nb)


def _by_simulation(run, exps, params, th0, B, logp, confidence, max_iter, tol, rel_step, verbose):
    """Bounded trust-region least squares (``scipy.optimize.least_squares``, ``trf``) in
    z = log(theta) for positive parameters and z = theta / |start| for the others; the Jacobian
    is forward differences with step ``rel_step`` in z (into the feasible side at a bound), all
    columns from one batched simulation."""
    from scipy.optimize import least_squares
    npar = len(params)
    ys = [e[2] for e in exps]
    y = np.concatenate(ys)
    scale = np.where(np.abs(th0) > 0, np.abs(th0), 1.0)
    with np.errstate(divide="ignore"):
        lo_z = np.where(logp, np.log(np.maximum(B[:, 0], 0.0)), B[:, 0] / scale)
        hi_z = np.where(logp, np.log(B[:, 1]), B[:, 1] / scale)

    def theta_of(z):
        return np.where(logp, np.exp(np.where(logp, z, 0.0)), z * scale)

    z0 = np.where(logp, np.log(np.where(logp, th0, 1.0)), th0 / scale)
    z0 = np.clip(z0, lo_z, hi_z)
    cache = {}
    ysc = float(np.sqrt(np.mean(y ** 2))) or 1.0

    def resid(z):
        key = z.tobytes()
        if key not in cache:
            th = theta_of(z)
            r = None
            if np.all(np.isfinite(th)):
                try:
                    r = (run(th[None])[:, 0] - y) / ysc
                except MicrocosimError as exc:      # e.g. a parameter out of the block's range
                    log.debug("greybox: trial parameters %s rejected: %s", th, exc)
            if r is None or not np.all(np.isfinite(r)):
                r = np.full(y.size, np.inf)         # the trust region shrinks and retries
            cache.clear()
            cache[key] = (r, None)
        return cache[key][0]

    def jac(z):
        key = z.tobytes()
        dz = rel_step * np.maximum(np.abs(np.where(logp, 1.0, z)), 1.0)
        dz = np.where(z + dz > hi_z, -dz, dz)          # stay feasible at an upper bound
        batch = np.vstack([theta_of(z)] + [theta_of(z + dz[i] * np.eye(npar)[i]) for i in range(npar)])
        Y = run(batch)
        r = (Y[:, 0] - y) / ysc
        J = (Y[:, 1:] - Y[:, :1]) / ysc / dz[None, :]
        cache.clear()
        cache[key] = (r, J)
        return J

    with np.errstate(all="ignore"):
        sol = least_squares(resid, z0, jac=jac, bounds=(lo_z, hi_z), method="trf", x_scale=1.0,
                            ftol=max(tol, 1e-15), xtol=1e-10, gtol=1e-12, max_nfev=max_iter * 4,
                            verbose=2 if verbose else 0)
    z = sol.x
    th = theta_of(z)
    Jz = jac(z)
    r = cache[z.tobytes()][0] * ysc
    dth_dz = np.where(logp, th, scale)
    J_theta = Jz * ysc / dth_dz[None, :]
    yhat = []
    r0 = 0
    for yy in ys:
        yhat.append(yy + r[r0:r0 + yy.size])
        r0 += yy.size
    est = _finish(params, th, J_theta, -r, npar, confidence, yhat, ys,
                  "trust-region least squares, finite-difference Jacobian via batched cosim.simulate",
                  int(sol.nfev), info={"_J_theta": J_theta, "status": int(sol.status),
                                       "active_bounds": sol.active_mask.tolist()})
    return est
