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

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ._stats import intervals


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


def symbolic_dynamics(block) -> SymbolicDynamics | None:
    fn = getattr(block, "casadi_dynamics", None)
    if callable(fn):
        return fn()
    for klass in type(block).__mro__:
        if klass in _REGISTRY:
            return _REGISTRY[klass](block)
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
    """Estimated parameters with their uncertainty."""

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

    @property
    def params(self) -> dict:
        return dict(zip(self.names, map(float, self.theta)))

    def report(self) -> str:
        lines = [f"Gray-box estimate ({self.method}, {self.iterations} iterations, N = {self.n_samples})",
                 f"  {'parameter':>12s} {'value':>14s} {'std err':>12s} {'%.0f%% CI' % (100 * self.confidence):>30s}"]
        for nm, v, s, (lo, hi) in zip(self.names, self.theta, self.stderr, self.ci):
            lines.append(f"  {nm:>12s} {v:14.6g} {s:12.4g}   [{lo:13.6g}, {hi:13.6g}]")
        lines.append(f"  fit (NRMSE) = {self.fit_percent:.2f} %, noise std = {self.sigma:.4g}")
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
        cov = s2 * np.linalg.pinv(J.T @ J)
    stderr, ci = intervals(theta, cov, dof, confidence)
    yall = np.concatenate(ys)
    yb = np.concatenate([y - y.mean() for y in ys])
    fit = float(100 * (1 - np.linalg.norm(r) / np.linalg.norm(yb))) if np.any(yb) else float("nan")
    res = [y - yh for y, yh in zip(ys, yhat)]
    return GreyboxEstimate(names=list(names), theta=np.asarray(theta, float), cov=cov, stderr=stderr,
                           ci=ci, confidence=confidence, sigma=math.sqrt(s2), fit_percent=fit,
                           yhat=yhat, residuals=res, n_samples=int(yall.size), method=method,
                           iterations=iters, x0=x0, info=info or {})


# ------------------------------------------------------------------------------ entry point
def estimate(block, data, params, *, initial: dict | None = None, values: dict | None = None,
             input: str | list | None = None, output: str = "y", method: str = "gauss-newton",
             x0=None, estimate_x0: bool = False, segment: int = 50, substeps: int = 2,
             bounds: dict | None = None, confidence: float = 0.95, max_iter: int = 50,
             tol: float = 1e-10, step: float | None = None, rel_step: float = 1e-6,
             verbose: bool = False) -> GreyboxEstimate:
    """Estimate parameters ``params`` (names) of ``block`` from ``data`` (``(t, u, y)`` with the
    input held between samples, an Experiment, or a list of them: several experiments).

    ``initial``: starting values (default: the block's parameter values, with ``values``);
    ``values``: fixed values of the other parameters; ``input``: the block input(s) the data's
    ``u`` drives (default: its single input); ``output``: the measured output.
    ``method``: ``"gauss-newton"`` / ``"ipopt"`` (symbolic multiple shooting, needs a symbolic
    form) or ``"simulate"`` (finite-difference Gauss-Newton through batched ``cosim.simulate``).
    ``segment``: samples per shooting segment; ``substeps``: RK4 sub-steps per sample interval.
    ``x0``: initial state (default the block's start values); ``estimate_x0`` frees it per
    experiment (symbolic routes; ``result.x0`` is the first experiment's, all are in
    ``result.info["x0_per_experiment"]``). ``bounds``: name -> (lo, hi) (IPOPT and the simulation
    route; Gauss-Newton is unconstrained in the parameters).
    """
    params = list(params)
    if not params:
        raise ValueError("greybox.estimate: give at least one parameter name to estimate")
    known = block.parameters
    for p in params:
        if p not in known:
            raise ValueError(f"greybox.estimate: block {block.type_name} has no parameter {p!r} "
                             f"(it has {sorted(known)})")
    vals = {k: float(np.asarray(v.start, float)) for k, v in known.items() if v.type == "float"
            and v.shape == ()}
    vals.update(values or {})
    init = {p: float(vals[p]) for p in params}
    init.update(initial or {})
    exps = _experiments(data)
    if method in ("gauss-newton", "ipopt"):
        sym = symbolic_dynamics(block)
        if sym is None:
            raise ValueError(f"block {block.type_name} has no symbolic form (no casadi_dynamics() "
                             f"and no registered adapter): use method='simulate'")
        return _shooting(sym, exps, params, init, vals, output, method, x0, estimate_x0, segment,
                         substeps, bounds or {}, confidence, max_iter, tol, verbose)
    if method == "simulate":
        return _by_simulation(block, exps, params, init, vals, input, output, bounds or {},
                              confidence, max_iter, tol, step, rel_step, verbose)
    raise ValueError(f"method must be 'gauss-newton', 'ipopt' or 'simulate', got {method!r}")


# ------------------------------------------------------------------------------ multiple shooting
def _shooting(sym, exps, params, init, vals, output, method, x0, estimate_x0, segment, substeps,
              bounds, confidence, max_iter, tol, verbose):
    import casadi as ca
    nx, nu = len(sym.states), len(sym.inputs)
    npar = len(params)
    scale = np.array([abs(init[p]) if init[p] != 0 else 1.0 for p in params])
    ths = ca.SX.sym("th", npar)                     # scaled free parameters
    pdict = {k: ca.SX(v) for k, v in vals.items()}
    for i, p in enumerate(params):
        pdict[p] = ths[i] * scale[i]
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
    w0 = [np.ones(npar)]
    resid, cons = [], []
    layout = []
    for (t, U, y) in exps:
        N = t.size
        h = np.diff(t)
        starts = list(range(0, N - 1, segment))
        S = len(starts)
        Xn = ca.MX.sym("X", nx, S)
        W.append(ca.vec(Xn))
        # initial node guess: simulate with the initial parameters
        Xsim = np.array(F.mapaccum(N - 1)(x0v, np.vstack([U[:-1].T, h[None]]), np.ones(npar)))
        Xsim = np.column_stack((x0v, Xsim))
        w0.append(Xsim[:, starts].T.ravel())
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
                cons.append(xend - Xn[:, j + 1])
        if not estimate_x0:
            cons.append(Xn[:, 0] - x0v)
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
        for i, p in enumerate(params):
            if p in bounds:
                lo, hi = bounds[p]
                lbx[i] = -np.inf if lo is None else lo / scale[i]
                ubx[i] = np.inf if hi is None else hi / scale[i]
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
                print(f"  GN {iters}: cost {0.5 * rk @ rk:.6g}, |c| {np.max(np.abs(ck)) if ck.size else 0:.2e}")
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
    cov_w = Kinv[:npar, :npar] * np.outer(scale, scale)
    theta = wk[:npar] * scale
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
    if estimate_x0:
        # the first shooting node of each experiment is its start state
        firsts, off = [], npar
        for (t, U, y) in exps:
            firsts.append(wk[off:off + nx].copy())
            off += nx * len(range(0, t.size - 1, segment))
        est.x0 = firsts[0]
        est.info["x0_per_experiment"] = firsts
    return est


# ------------------------------------------------------------------------------ simulation route
def _by_simulation(block, exps, params, init, vals, input, output, bounds, confidence, max_iter,
                   tol, step, rel_step, verbose):
    from cosim import DiagramBuilder, simulate
    from .blocks import Playback
    inputs = [input] if isinstance(input, str) else (list(input) if input else None)
    if inputs is None:
        req = [k for k, v in block.inputs.items()]
        if len(req) != 1:
            raise ValueError(f"greybox: block {block.type_name} has inputs {req}: say which one the "
                             f"data drives with input=...")
        inputs = req
    if output not in block.outputs:
        raise ValueError(f"greybox: block {block.type_name} has no output {output!r}")
    npar = len(params)
    lo = np.array([bounds.get(p, (None, None))[0] if bounds.get(p, (None, None))[0] is not None
                   else -np.inf for p in params])
    hi = np.array([bounds.get(p, (None, None))[1] if bounds.get(p, (None, None))[1] is not None
                   else np.inf for p in params])
    for p in params:
        v = block.parameters[p]
        if v.min is not None:
            lo[params.index(p)] = max(lo[params.index(p)], v.min)
        if v.max is not None:
            hi[params.index(p)] = min(hi[params.index(p)], v.max)

    def run(theta_batch):
        """Outputs at the sample times for each parameter vector (rows): one batched run per
        experiment."""
        nb = theta_batch.shape[0]
        outs = []
        for (t, U, y) in exps:
            b = DiagramBuilder("greybox")
            b.add("plant", block)
            for j, name in enumerate(inputs):
                b.add(f"src{j}", Playback(t, U[:, j], unit=block.inputs[name].unit))
                b.connect(f"src{j}.y", f"plant.{name}")
            d = b.build()
            h = step or float(np.min(np.diff(t)))
            vv = {f"plant.{k}": v for k, v in vals.items() if k not in params}
            for i, p in enumerate(params):
                vv[f"plant.{p}"] = theta_batch[:, i] if nb > 1 else float(theta_batch[0, i])
            res = simulate(d, float(t[-1]), t0=float(t[0]), step=h, n=nb, values=vv,
                           record=[f"plant.{output}"], interval=h, progress=False)
            Y = res.batched(f"plant.{output}").reshape(res.time.size, nb)
            outs.append(np.column_stack([np.interp(t, res.time, Y[:, i]) for i in range(nb)]))
        return np.vstack(outs)                         # (Ntot, nb)

    ys = [e[2] for e in exps]
    y = np.concatenate(ys)
    th = np.array([init[p] for p in params], float)
    mu = 1e-3
    iters = 0

    def jac_and_res(th):
        dth = rel_step * np.maximum(np.abs(th), 1e-12)
        batch = np.vstack([th] + [th + dth[i] * np.eye(npar)[i] for i in range(npar)])
        Y = run(batch)
        r = Y[:, 0] - y
        J = (Y[:, 1:] - Y[:, :1]) / dth
        return r, J

    r, J = jac_and_res(th)
    cost = 0.5 * r @ r
    for iters in range(1, max_iter + 1):
        D = np.diag(np.maximum(np.diag(J.T @ J), 1e-300))
        g = J.T @ r
        improved = False
        for _ in range(12):
            dth = -np.linalg.solve(J.T @ J + mu * D, g)
            tn = np.clip(th + dth, lo, hi)
            rn = run(tn[None])[:, 0] - y
            cn = 0.5 * rn @ rn
            if np.isfinite(cn) and cn < cost:
                improved = True
                break
            mu *= 10
        if not improved:
            break
        rel = np.max(np.abs(tn - th) / np.maximum(np.abs(th), 1e-300))
        th = tn
        mu = max(mu / 10, 1e-12)
        r, J = jac_and_res(th)
        dc = cost - 0.5 * r @ r
        cost = 0.5 * r @ r
        if verbose:
            print(f"  LM {iters}: cost {cost:.6g}, params {th}")
        if rel < 1e-8 or dc <= tol * cost:
            break
    yhat = []
    r0 = 0
    for yy in ys:
        yhat.append(yy + r[r0:r0 + yy.size])
        r0 += yy.size
    return _finish(params, th, J, -r, npar, confidence, yhat, ys,
                   "finite-difference Gauss-Newton via batched cosim.simulate", iters)
