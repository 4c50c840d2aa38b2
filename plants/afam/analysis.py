"""AFAM workspace, repeatability, Table I uncertainty grid, b0 bounds and plots (seed 3.2.2).

Everything is in µm and uses the batched FK of :mod:`plants.afam.kkt` (:mod:`plants.afam`: model,
decisions on decisions D9, D11, D12, D13; the numbers are in docs/reproduction.md).

* :func:`workspace` - inputs x1, y1, x2, y2 each on ``levels`` points over 0 ... 50 µm
  (10 levels -> 10⁴ runs, as in the text), tip cloud (Fig. 3-6).
* :func:`repeatability` - the same over 0 ... 10 nm around X = 0 (Fig. 3-7).
* :func:`uncertainty_grid` - the Table I Monte Carlo grid, levels (3, 3, 3, 3, 21, 7, 7, 7, 7)
  = 4,084,101 runs (decision D9), tip cloud (Fig. 3-5). a0 and c0 enter only the tip formula
  (3-13 ... 3-19), so ``reuse="a0c0"`` (default) solves the 9×9 KKT system 3⁰·3²·21·7⁴ = 453,789
  times and evaluates the tip 4,084,101 times. ``reuse="translation"`` also uses that the
  mechanism depends only on P1 - P2 (xc1 - xc2 and yc1 - yc2 take 13 values each):
  31,941 solves, the solutions translated. ``reuse="none"`` solves all 4,084,101.
* :func:`b0_min` / :func:`b0_bounds` - decision D11: the smallest b0 for which the cable can
  reach the arm, at X = 0, over the workspace and over the Table I grid.
* :func:`plot_robot` (Fig. 3-3), :func:`plot_stage_trajectories` (Fig. 3-4), :func:`plot_cloud`
  (Figs. 3-5 ... 3-7), :func:`write_figures` (all five).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from .kkt import fk, solve_kkt
from .model import TABLE_I, AFAMParams, kkt_params, tip_position
from .planner import plan_line

__all__ = ["GRID_ORDER", "GridResult", "extent", "workspace", "repeatability", "grid_levels",
           "uncertainty_grid", "one_at_a_time", "b0_min", "b0_bounds", "plot_robot",
           "plot_stage_trajectories", "plot_cloud", "write_figures"]

#: Table I order of the grid axes
GRID_ORDER = ("a0", "c0", "d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")


def extent(points):
    """Bounding-box size (max - min per axis) of a point cloud (..., 3)."""
    pts = np.asarray(points).reshape(-1, 3)
    return pts.max(axis=0) - pts.min(axis=0)


def _input_grid(lo, hi, levels, center=None):
    v = np.linspace(lo, hi, levels)
    X = np.stack(np.meshgrid(v, v, v, v, indexing="ij"), axis=-1).reshape(-1, 4)
    return X if center is None else X + np.asarray(center, float)


def workspace(p: AFAMParams = AFAMParams(), lo=0.0, hi=50.0, levels=10, backend="numba"):
    """Tip workspace: each input on ``levels`` points over [lo, hi] µm. Returns (tips (N, 3), X (N, 4))."""
    X = _input_grid(lo, hi, levels)
    return fk(X, p, backend=backend).tip, X


def repeatability(p: AFAMParams = AFAMParams(), lo=0.0, hi=0.01, levels=10, center=(0, 0, 0, 0),
                  backend="numba"):
    """Tip spread for inputs within the stage resolution (0 ... 10 nm) around ``center``."""
    X = _input_grid(lo, hi, levels, center)
    return fk(X, p, backend=backend).tip, X


def grid_levels(p: AFAMParams = AFAMParams(), subset=None):
    """Values of each Table I parameter on the grid: nominal (from ``p``) + linspace(-bound, bound, levels).

    ``subset`` maps a name to a smaller number of levels (1 = nominal only) for quick sub-grids.
    """
    out = {}
    for name in GRID_ORDER:
        _, bound, levels, _ = TABLE_I[name]
        if subset and name in subset:
            levels = int(subset[name])
        off = np.linspace(-bound, bound, levels) if levels > 1 else np.zeros(1)
        out[name] = getattr(p, name) + off
    return out


@dataclass
class GridResult:
    tips: np.ndarray        #: tip positions, shape (levels in GRID_ORDER) + (3,)
    levels: dict            #: name -> values on the grid
    runs: int               #: number of tip evaluations (4,084,101 for the full grid)
    kkt_solves: int         #: number of 9×9 KKT Newton solves done
    seconds: float          #: wall time of the solves + tips (JIT compile excluded)
    iterations: np.ndarray  #: Newton iterations per KKT solve


def uncertainty_grid(p: AFAMParams = AFAMParams(), X=(0.0, 0.0, 0.0, 0.0), reuse="a0c0",
                     backend="numba", subset=None) -> GridResult:
    """Table I uncertainty grid at stage inputs ``X`` (decision D9: 3⁴·21·7⁴ = 4,084,101 runs)."""
    if reuse not in ("none", "a0c0", "translation"):
        raise ValueError("reuse must be 'none', 'a0c0' or 'translation'")
    lv = grid_levels(p, subset)
    X = np.asarray(X, float)
    nominal = fk(X, p)          # also warms the JIT
    w0 = nominal.w[0]
    t0 = time.perf_counter()
    kin = ("d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")
    shape_kin = tuple(len(lv[k]) for k in kin)
    na, nc = len(lv["a0"]), len(lv["c0"])
    if reuse == "translation":
        # the KKT solution depends on the anchors only through P1 - P2: solve on the unique
        # (d0, h0, l0, xc1 - xc2, yc1 - yc2), then translate b and r by (xc2 - p.xc2, yc2 - p.yc2)
        dxs = np.unique(np.round(lv["xc1"][:, None] - lv["xc2"][None, :], 9))
        dys = np.unique(np.round(lv["yc1"][:, None] - lv["yc2"][None, :], 9))
        D0, H0, L0, DX, DY = np.meshgrid(lv["d0"], lv["h0"], lv["l0"], dxs, dys, indexing="ij")
        q = np.stack([X[0] + p.xc2 + DX.ravel(), X[1] + p.yc2 + DY.ravel(),
                      np.full(DX.size, X[2] + p.xc2), np.full(DX.size, X[3] + p.yc2),
                      np.full(DX.size, p.b0), D0.ravel(), H0.ravel(), L0.ravel()], axis=1)
        wu, iters = solve_kkt(q, w0, backend=backend)
        wu = wu.reshape(D0.shape + (9,))
        ix = np.searchsorted(dxs, np.round(lv["xc1"][:, None] - lv["xc2"][None, :], 9))   # (7, 7)
        iy = np.searchsorted(dys, np.round(lv["yc1"][:, None] - lv["yc2"][None, :], 9))
        # full kinematic mesh indices (d0, h0, l0, xc1, yc1, xc2, yc2)
        w = wu[:, :, :, ix[:, None, :, None], iy[None, :, None, :], :]   # (3,3,21,7,7,7,7,9)
        sx = (lv["xc2"] - p.xc2)[None, None, :, None]
        sy = (lv["yc2"] - p.yc2)[None, None, None, :]
        w = w.copy()
        w[..., 0] += sx
        w[..., 3] += sx
        w[..., 1] += sy
        w[..., 4] += sy
        w = w.reshape(-1, 9)
        solves = q.shape[0]
    else:
        M = np.meshgrid(*[lv[k] for k in kin], indexing="ij")
        D0, H0, L0, XC1, YC1, XC2, YC2 = (m.ravel() for m in M)
        q = np.stack([X[0] + XC1, X[1] + YC1, X[2] + XC2, X[3] + YC2, np.full(D0.size, p.b0),
                      D0, H0, L0], axis=1)
        if reuse == "none":      # literally one KKT solve per run, a0 and c0 included
            qa = np.broadcast_to(q, (na * nc,) + q.shape).reshape(-1, 8)
            wa, iters = solve_kkt(qa, w0, backend=backend)
            solves = qa.shape[0]
            w = wa.reshape(na, nc, -1, 9)
        else:
            w, iters = solve_kkt(q, w0, backend=backend)
            solves = q.shape[0]
    if (iters <= 0).any():
        raise RuntimeError(f"{(iters <= 0).sum()} grid KKT solves failed")
    h0 = np.meshgrid(*[lv[k] for k in kin], indexing="ij")[1].ravel()
    a0 = lv["a0"][:, None, None]
    c0 = lv["c0"][None, :, None]
    tips = tip_position(w, a0, p.b0, c0, h0, p.tip_side)      # (na, nc, M, 3)
    tips = tips.reshape((na, nc) + shape_kin + (3,))
    seconds = time.perf_counter() - t0
    return GridResult(tips=tips, levels=lv, runs=int(np.prod(tips.shape[:-1])), kkt_solves=int(solves),
                      seconds=seconds, iterations=iters)


def one_at_a_time(p: AFAMParams = AFAMParams(), X=(0.0, 0.0, 0.0, 0.0)):
    """Tip extent (3,) when each Table I parameter alone sweeps its levels, others nominal."""
    out = {}
    for name in GRID_ORDER:
        sub = {k: (TABLE_I[k][2] if k == name else 1) for k in GRID_ORDER}
        g = uncertainty_grid(p, X=X, subset=sub)
        out[name] = extent(g.tips)
    return out


# ---------------------------------------------------------------------------------------- b0 bounds

def b0_min(q, n_phi=361, n_refine=101):
    """Smallest b0 for which the FK is feasible, for KKT parameter rows ``q`` (..., 8) (b0 ignored).

    With the pivot at angle φ on the d0-circle and ``v = r - P1``, the farthest the arm tip point b
    can be from P1 is ``√(|v|² + 2 b0 m + b0²)``, ``m = √((v·u)² + v_z²)`` (b in the vertical plane
    through r - P2, 3-7). The cable 3-4 can be met iff that reaches l0 for some φ, i.e.
    ``b0 ≥ min_φ (-m + √(m² - |v|² + l0²))``. (The near side, |v| - b0 ≤ l0, holds here.)
    """
    q = np.asarray(q, float)
    shp = q.shape[:-1]
    q = q.reshape(-1, 8)

    def f(phi, qq):
        X1, Y1, X2, Y2, _, d0, h0, l0 = (qq[:, i:i + 1] for i in range(8))
        c, s = np.cos(phi), np.sin(phi)
        vx, vy = X2 + d0 * c - X1, Y2 + d0 * s - Y1
        m = np.sqrt((vx * c + vy * s) ** 2 + h0 ** 2)
        v2 = vx * vx + vy * vy + h0 * h0
        return -m + np.sqrt(m * m - v2 + l0 * l0)

    out = np.empty(q.shape[0])
    phi = np.linspace(-np.pi, np.pi, n_phi)
    dphi = phi[1] - phi[0]
    for s in range(0, q.shape[0], 2048):
        qq = q[s:s + 2048]
        v = f(phi[None, :], qq)
        k = np.argmin(v, axis=1)
        fine = phi[k][:, None] + np.linspace(-dphi, dphi, n_refine)[None, :]
        v2 = f(fine, qq)
        k2 = np.argmin(v2, axis=1)
        half = 2 * dphi / n_refine
        fine2 = fine[np.arange(len(qq)), k2][:, None] + np.linspace(-half, half, n_refine)[None, :]
        out[s:s + 2048] = f(fine2, qq).min(axis=1)
    return out.reshape(shp)


def b0_bounds(p: AFAMParams = AFAMParams()):
    """decision D11 numbers (µm): lower bounds on b0 at X = 0, over the 0-50 µm workspace
    (5⁴ input grid) and over the whole Table I grid (all 31,941 distinct relative geometries), and
    the upper bound a0 from 3-19; plus the chosen value."""
    X0 = np.zeros(4)
    at0 = float(b0_min(kkt_params(X0, p)))
    ws = float(b0_min(kkt_params(_input_grid(0.0, 50.0, 5), p)).max())
    lv = grid_levels(p)
    dxs = np.unique(np.round(lv["xc1"][:, None] - lv["xc2"][None, :], 9))
    dys = np.unique(np.round(lv["yc1"][:, None] - lv["yc2"][None, :], 9))
    D0, H0, L0, DX, DY = (m.ravel() for m in np.meshgrid(lv["d0"], lv["h0"], lv["l0"], dxs, dys, indexing="ij"))
    q = np.stack([p.xc2 + DX, p.yc2 + DY, np.full(DX.size, p.xc2), np.full(DX.size, p.yc2),
                  np.full(DX.size, p.b0), D0, H0, L0], axis=1)
    grid = float(b0_min(q).max())
    return {"b0_min_at_X0": at0, "b0_min_workspace": ws, "b0_min_table_I_grid": grid,
            "b0_max_a0": p.a0, "b0_chosen": p.b0}


# ---------------------------------------------------------------------------------------- plots

def _figure(**kw):
    """A matplotlib Figure built directly (no pyplot, the user's backend is left alone)."""
    from matplotlib.figure import Figure
    return Figure(**kw)


def _box(ax, pts, **kw):
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c = np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]],
                  [lo[0], lo[1], hi[2]], [hi[0], lo[1], hi[2]], [hi[0], hi[1], hi[2]], [lo[0], hi[1], hi[2]]])
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)):
        ax.plot(*c[[i, j]].T, **kw)


def plot_cloud(points, path, title="AFAM tip", unit="µm", scale=1.0, projection="xy",
               max_points=20000, seed=0):
    """3-D scatter with its bounding box plus a 2-D projection (like Figs. 3-5 ... 3-7). Writes PNG."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) > max_points:
        idx = np.random.default_rng(seed).choice(len(pts), max_points, replace=False)
        idx = np.union1d(idx, np.r_[pts.argmin(axis=0), pts.argmax(axis=0)])
        pts = pts[idx]
    pts = (pts - pts.mean(axis=0)) * scale if unit == "nm" else pts
    ext = extent(pts)
    fig = _figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, c=pts[:, 2], cmap="viridis")
    _box(ax, pts, color="k", lw=0.6)
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    ax.set_zlabel(f"z ({unit})")
    ax.set_title(f"{title}\nbox {ext[0]:.3g} × {ext[1]:.3g} × {ext[2]:.3g} {unit}", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    i, j = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[projection]
    ax2.scatter(pts[:, i], pts[:, j], s=1)
    ax2.set_xlabel(f"{projection[0]} ({unit})")
    ax2.set_ylabel(f"{projection[1]} ({unit})")
    ax2.set_title(f"projection on {projection.upper()}", fontsize=9)
    ax2.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_robot(plan, p: AFAMParams, path):
    """Robot poses at the start and end of a plan and the tip line in green (like Fig. 3-3)."""
    fig = _figure(figsize=(10, 5))
    for k, (view, lim) in enumerate(((None, None), ("zoom", None))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        for idx, col in ((0, "tab:blue"), (len(plan.X) - 1, "tab:red")):
            Xk = plan.X[idx]
            P1 = np.array([Xk[0] + p.xc1, Xk[1] + p.yc1, 0.0])
            P2 = np.array([Xk[2] + p.xc2, Xk[3] + p.yc2, p.h0])
            b, r, tip = plan.b[idx], plan.r[idx], plan.tip[idx]
            t = r + p.a0 / p.b0 * (b - r)
            if view is None:
                ax.plot(*np.stack([P1, b]).T, color="0.5", lw=0.8)           # cable
            ax.plot(*np.stack([P2, r]).T, color=col, lw=1.5)                # flexible link
            ax.plot(*np.stack([r, b, t, tip]).T, color=col, lw=2.0)         # arm
            ax.scatter(*np.stack([P2, r, b, tip]).T, color=col, s=8)
        ax.plot(*plan.tip.T, color="green", lw=2.5)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
        ax.set_zlabel("z (µm)")
        ax.set_title("AFAM poses, tip line (green)" if view is None else "arm, zoomed", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_stage_trajectories(plan, path):
    """XY trajectories of stage 1 (top) and stage 2 (bottom) along a plan (like Fig. 3-4)."""
    fig = _figure(figsize=(5, 7))
    axs = fig.subplots(2, 1)
    for ax, (i, j), name in zip(axs, ((0, 1), (2, 3)), ("stage 1 (x1, y1)", "stage 2 (x2, y2)")):
        ax.plot(plan.X[:, i], plan.X[:, j], "o-", ms=2)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
        ax.set_title(name, fontsize=9)
        ax.grid(True, lw=0.3)
        ax.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def write_figures(outdir, p: AFAMParams = AFAMParams()):
    """Write PNGs like Figs. 3-3 ... 3-7 into ``outdir``; returns the paths."""
    os.makedirs(outdir, exist_ok=True)
    tip0 = fk(np.zeros(4), p).tip[0]
    plan = plan_line(tip0 + np.array([20.0, 20.0, -10.0]), np.zeros(4), p, step=2.0)
    paths = [plot_robot(plan, p, os.path.join(outdir, "fig3_3_afam_plan.png")),
             plot_stage_trajectories(plan, os.path.join(outdir, "fig3_4_afam_stages.png"))]
    g = uncertainty_grid(p)
    paths.append(plot_cloud(g.tips, os.path.join(outdir, "fig3_5_afam_uncertainty.png"),
                            title=f"tip uncertainty, Table I grid ({g.runs:,} runs)", projection="xy"))
    tips, _ = workspace(p)
    paths.append(plot_cloud(tips, os.path.join(outdir, "fig3_6_afam_workspace.png"),
                            title="tip workspace (inputs 0-50 µm)", projection="xy"))
    tips, _ = repeatability(p)
    paths.append(plot_cloud(tips, os.path.join(outdir, "fig3_7_afam_repeatability.png"),
                            title="tip repeatability (inputs 0-10 nm)", unit="nm", scale=1e3, projection="xz"))
    return paths
