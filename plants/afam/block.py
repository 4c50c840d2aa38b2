"""The AFAM forward kinematics as a co-simulation block (SI ports and parameters)."""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Local, Output, Parameter
from cosim.errors import SimulationError

from .kkt import solve_kkt
from .model import TABLE_I, initial_guess, tip_position

__all__ = ["AFAMArm"]


def _table_i(name, **kw):
    """A Parameter whose default, unit and source are Table I's row ``name``."""
    row = TABLE_I[name]
    return Parameter(row.value, unit=row.unit, source=row.source, description=row.nominal.description, **kw)


class AFAMArm(Block):
    """AFAM arm kinematics as a co-simulation block (eqs. 3-4 ... 3-19).

    Inputs: stage displacements x1, y1, x2, y2 (m). Output ``tip`` (3,) in m, direct
    feed-through. Parameters: Table I in m; ``b0`` = a0/2 (decision D11) and ``tip_side`` = -1
    (offset toward the substrate, decision D12) as in :class:`plants.afam.AFAMParams`. Each
    output call solves the 9×9 KKT system per instance (batched numba Newton of
    :mod:`plants.afam.kkt`) warm-started from the last solution; no states.
    """

    a0 = _table_i("a0", min=0.0)
    b0 = Parameter(0.5 * TABLE_I["a0"].value, unit="m", min=0.0, source="decision D11: a0/2",
                   description="pivot to middle control point b (3-5)")
    c0 = _table_i("c0")
    d0 = _table_i("d0", min=0.0)
    h0 = _table_i("h0", min=0.0)
    l0 = _table_i("l0", min=0.0)
    xc1 = _table_i("xc1")
    yc1 = _table_i("yc1")
    xc2 = _table_i("xc2")
    yc2 = _table_i("yc2")
    tip_side = Parameter(-1.0, unit="1", description="-1: tip offset toward the substrate, +1: away",
                         source="decision D12")
    x1 = Input(0.0, unit="m")
    y1 = Input(0.0, unit="m")
    x2 = Input(0.0, unit="m")
    y2 = Input(0.0, unit="m")
    tip = Output(unit="m", shape=(3,), depends_on=("x1", "y1", "x2", "y2"))
    kkt_w = Local(np.nan, shape=(9,), description="last KKT solution (positions m, multipliers 1/m): warm start")

    def init(self, s, t0):
        s.kkt_w = np.full((s.n, 9), np.nan)

    def output(self, s, t):
        q = np.empty((s.n, 8))
        q[:, 0] = s.x1 + s.xc1
        q[:, 1] = s.y1 + s.yc1
        q[:, 2] = s.x2 + s.xc2
        q[:, 3] = s.y2 + s.yc2
        q[:, 4] = s.b0
        q[:, 5] = s.d0
        q[:, 6] = s.h0
        q[:, 7] = s.l0
        w0 = s.kkt_w if np.isfinite(s.kkt_w).all() else initial_guess(q)
        w, it = solve_kkt(q, w0)
        bad = it <= 0
        if bad.any():
            w[bad], it[bad] = solve_kkt(q[bad], initial_guess(q[bad]))
            if (it <= 0).any():
                i = int(np.flatnonzero(it <= 0)[0])
                raise SimulationError(f"block {s._path!r}: AFAM FK did not converge for instance {i} "
                                      f"at t = {t!r} s (inputs x1, y1, x2, y2 = "
                                      f"{[float(v[i]) for v in (s.x1, s.y1, s.x2, s.y2)]} m)")
        s.kkt_w = w
        side = np.where(np.asarray(s.tip_side) < 0, -1.0, 1.0)
        s.tip = tip_position(w, s.a0, s.b0, s.c0, s.h0, side)
