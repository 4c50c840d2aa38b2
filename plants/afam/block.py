"""The AFAM forward kinematics as a co-simulation block (SI ports and parameters)."""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Local, Output, Parameter
from cosim.errors import SimulationError

from .kkt import solve_kkt
from .model import TABLE_I, initial_guess, tip_position

__all__ = ["AFAMArm"]

UM = 1e-6    #: m per µm (Table I is printed in µm)
_SRC = "Table I"


def _table_i(name):
    return TABLE_I[name][0] * UM


class AFAMArm(Block):
    """AFAM arm kinematics as a co-simulation block (eqs. 3-4 ... 3-19).

    Inputs: stage displacements x1, y1, x2, y2 (m). Output ``tip`` (3,) in m, direct
    feed-through. Parameters: Table I in m; ``b0`` = a0/2 (decision D11) and ``tip_side`` = -1
    (offset toward the substrate, decision D12) as in :class:`plants.afam.AFAMParams`. Each
    output call solves the 9×9 KKT system per instance (batched numba Newton of
    :mod:`plants.afam.kkt`, in µm internally for scaling) warm-started from the last solution; no
    states.
    """

    a0 = Parameter(_table_i("a0"), unit="m", min=0.0, source=_SRC)
    b0 = Parameter(0.5 * _table_i("a0"), unit="m", min=0.0, source="decision D11: a0/2")
    c0 = Parameter(_table_i("c0"), unit="m", source=_SRC)
    d0 = Parameter(_table_i("d0"), unit="m", min=0.0, source=_SRC)
    h0 = Parameter(_table_i("h0"), unit="m", min=0.0, source=_SRC)
    l0 = Parameter(_table_i("l0"), unit="m", min=0.0, source=_SRC)
    xc1 = Parameter(_table_i("xc1"), unit="m", source=_SRC)
    yc1 = Parameter(_table_i("yc1"), unit="m", source=_SRC)
    xc2 = Parameter(_table_i("xc2"), unit="m", source=_SRC)
    yc2 = Parameter(_table_i("yc2"), unit="m", source=_SRC)
    tip_side = Parameter(-1.0, unit="1", description="-1: tip offset toward the substrate, +1: away",
                         source="decision D12")
    x1 = Input(0.0, unit="m")
    y1 = Input(0.0, unit="m")
    x2 = Input(0.0, unit="m")
    y2 = Input(0.0, unit="m")
    tip = Output(unit="m", shape=(3,), depends_on=("x1", "y1", "x2", "y2"))
    kkt_w = Local(np.nan, shape=(9,), description="last KKT solution (µm, multipliers): warm start")

    def init(self, s, t0):
        s.kkt_w = np.full((s.n, 9), np.nan)

    def output(self, s, t):
        um = 1.0 / UM
        q = np.empty((s.n, 8))
        q[:, 0] = (s.x1 + s.xc1) * um
        q[:, 1] = (s.y1 + s.yc1) * um
        q[:, 2] = (s.x2 + s.xc2) * um
        q[:, 3] = (s.y2 + s.yc2) * um
        q[:, 4] = s.b0 * um
        q[:, 5] = s.d0 * um
        q[:, 6] = s.h0 * um
        q[:, 7] = s.l0 * um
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
        s.tip = tip_position(w, s.a0 * um, s.b0 * um, s.c0 * um, s.h0 * um, side) * UM
