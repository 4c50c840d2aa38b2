"""AFAM arm kinematics (seed sections 3.1-3.2, Z. Yang 2023): the constrained-optimization model,
eqs. 3-3 ... 3-19, the Newton solver of Algorithm 3-1, the linear planner of Algorithm 3-2
(eq. 3-25) and Table I.

Modules (one concern each; the names below are importable from ``plants.afam`` directly and are
loaded on first use):

* :mod:`plants.afam.model` -- Table I, :class:`AFAMParams`, the KKT system 3-4 ... 3-12, the
  closed-form tip 3-13 ... 3-19, the reduced parametrization giving the Newton start point;
* :mod:`plants.afam.kkt` -- batched full-Newton KKT solves (parallel numba kernel with a
  hand-written 9x9 LU, numpy reference) and the batched FK :func:`fk`;
* :mod:`plants.afam.casadi_routes` -- FK by ``casadi.rootfinder`` and by IPOPT on 3-3, and the IK;
* :mod:`plants.afam.planner` -- Algorithm 3-2;
* :mod:`plants.afam.block` -- :class:`AFAMArm`, the FK as a co-simulation block (SI ports);
* :mod:`plants.afam.cli` -- ``microcosim afam ...``;
* :mod:`plants.afam.analysis` -- workspace, repeatability, Table I grid, b0 bounds, figures.

Units (decision D20): **SI** everywhere -- every public function, table, parameter and result is in
metres (multipliers in 1/m, angles in rad), the block :class:`AFAMArm` included. :data:`TABLE_I` is
the one source of Table I (rows of :class:`plants.presets.Quantity`: SI value, unit, printed µm
cell, table of origin). The solvers (:mod:`plants.afam.kkt`, :mod:`plants.afam.casadi_routes`)
non-dimensionalise the KKT system by the reference length ``L_REF`` = 1 µm internally, where their
absolute tolerances were verified; the CLI reads and prints µm (labelled) as a display choice.

Model (Fig. 3-1, 3-2). Inputs ``X = (x1, y1, x2, y2)`` are the stage displacements. Stage 1 carries
the cable anchor ``P1 = (x1 + xc1, y1 + yc1, 0)``; stage 2 the flexible link anchor
``P2 = (x2 + xc2, y2 + yc2, h0)``. Unknowns ``w = (xb, yb, zb, xr, yr, λ1, λ2, λ3, λ4)``: the middle
control point ``b``, the pivot ``r = (xr, yr, h0)`` and four multipliers.

* constraints (``h = 0``): cable 3-4 ``|b - P1|² = l0²``, arm 3-5 ``|b - r|² = b0²``, flexible link
  3-6 ``|r - P2|² = d0²`` (horizontal), arm-plane yaw 3-7 ``(r - P2) × (b - r) · ez = 0``;
* objective (3-3): **maximize** ``f = xb - x2 - xc2`` (decision D12: the text prints "minimize",
  but 3.1.2 derives it as maximizing cos θ, i.e. the smallest joint angle). With ``L = f - λ·h``
  the stationarity rows are 3-8 ... 3-12, with 3-11 read as ``... - λ4[(yb - yr) + (yr - Y2)]``
  (the printed minus sign inside is a typo: it is what ∂h4/∂xr gives). λ4 is kept as an unknown
  (square system); it vanishes at the solutions.
* FK solves the square 9×9 system 3-4 ... 3-12 by full Newton (Algorithm 3-1 with an exact
  Jacobian and unit step ``h = 1``). Independent routes: :func:`fk` (hand-coded Jacobian, numba
  kernel or numpy reference), :func:`fk_casadi` (symbolic Jacobian, ``casadi.rootfinder``) and
  :func:`fk_ipopt` (``nlpsol``/IPOPT on the optimization 3-3 itself). The start point comes from a
  reduced parametrization (pivot angle φ on the d0-circle, arm pitch ψ; the cable equation is then
  solved in closed form for ψ and xb is maximized over a φ grid), so the solver lands on the
  maximum, not on one of the other stationary points.
* tip (3-13 ... 3-19): ``t = r + (a0/b0)(b - r)``; the tip is ``t + s·c0·n`` with ``n`` the unit
  normal to the arm in its vertical plane (3-16 perpendicular, 3-18 same vertical plane, 3-19 the
  distance). 3-16/3-18/3-19 have exactly two solutions, ``s = ±1`` (decision D12). **We take
  s = -1, the offset toward the substrate** (``tip_side=-1``): at the nominal configuration it
  keeps the tip just above the substrate, which is what an end-effector for nano-object pushing
  does; ``tip_side=+1`` gives the other branch. The closed form replaces the Newton solve of
  3-16/3-18/3-19 suggested in the text (same roots, no iteration).

IK. Three tip coordinates cannot fix four stage inputs: the seed's IK (3-13 ... 3-23) leaves one
degree of freedom (3-20 ... 3-23 moreover force λ1 = 0, so they cannot be used as printed, decision D12). :func:`ik`
solves the FK optimality system 3-4 ... 3-12 *together with* the tip
equations for ``(w, X)`` with CasADi, and closes the redundancy either by ``fix={"y2": value}``
(one input held, a square 13×13 system) or, by default, by taking the inputs nearest to a reference
``x_ref`` (the exact form of the minimum-norm update of Algorithm 3-1's pseudo-inverse; the 25×25
optimality system of that least-distance problem is solved). ``fk(ik(target)) == target``.

Planner (Algorithm 3-2, eq. 3-25): ``Y(t) = Y0 + t·d`` with ``d`` the unit direction and a step
length ``step`` in m. As printed the loop ``while ‖Y(t) - Y‖ > tol: Y += step·d`` terminates only
when ``step`` divides the line length (otherwise it overshoots and runs away, decision D12);
:func:`plan_line` makes ``ceil(L/step)`` steps, the last one shortened to land on the target, and
solves the IK at each via point starting from (and nearest to) the previous inputs.

b0 (decision D11) is never given; it is :attr:`AFAMParams.b0`. **Default b0 = a0/2**: "middle
control point" (3.1.2) reads as the arm's midpoint, and it lies inside the window the geometry
leaves: the cable must reach the arm (:func:`plants.afam.analysis.b0_min`,
:func:`~plants.afam.analysis.b0_bounds` give the bounds, checked against the FK in the tests), 3-19
puts b between pivot and tip point (b0 < a0), and the nominal tip must stay above the substrate.
b0 is kept fixed in the Table I grid (not tied to a0), so a0 and c0 enter only the tip formula.

The numbers the model gives (tip at X = 0, workspace, repeatability, Table I grid, b0 bounds and
other b0) are tabulated in docs/reproduction.md ("AFAM"), generated by ``python docs/reproduce.py``
(``--only afam_...``); ``microcosim afam workspace``, ``... repeatability``, ``... grid``,
``... bounds`` print them too.
"""

from __future__ import annotations

from cosim.lazy import lazy_exports
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what IDEs and type checkers see; at run time the names load on first use
    from .block import AFAMArm  # noqa: F401
    from .casadi_routes import IKResult, fk_casadi, fk_ipopt, ik  # noqa: F401
    from .kkt import L_REF, FKResult, fk, solve_kkt  # noqa: F401
    from .model import (INPUTS, TABLE_I, AFAMParams, TableIRow, initial_guess, kkt_jacobian,  # noqa: F401
                        kkt_params, kkt_residual, reduced_curve, second_order_max,  # noqa: F401
                        tip_position, tip_residuals)  # noqa: F401
    from .planner import PlanResult, plan_line  # noqa: F401

_WHERE = {
    "INPUTS": "model", "TABLE_I": "model", "TableIRow": "model", "AFAMParams": "model", "kkt_params": "model",
    "kkt_residual": "model", "kkt_jacobian": "model", "initial_guess": "model",
    "reduced_curve": "model", "tip_position": "model", "tip_residuals": "model",
    "second_order_max": "model",
    "solve_kkt": "kkt", "FKResult": "kkt", "fk": "kkt", "L_REF": "kkt",
    "fk_casadi": "casadi_routes", "fk_ipopt": "casadi_routes", "IKResult": "casadi_routes",
    "ik": "casadi_routes",
    "PlanResult": "planner", "plan_line": "planner",
    "AFAMArm": "block",
}

__all__ = sorted(_WHERE)


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
