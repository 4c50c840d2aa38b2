"""Small cosim blocks with known answers for the study tests (imported by Dask workers too)."""

from __future__ import annotations

import os
import time

import numpy as np

from cosim import Block, DiagramBuilder, Output, Parameter, State
from cosim.errors import SimulationError
from cosim.library import Constant, FirstOrder


class Ishigami(Block):
    """y = sin x1 + a sin² x2 + b x3⁴ sin x1 (Ishigami & Homma 1990; a = 7, b = 0.1)."""

    x1 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    x2 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    x3 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    a = Parameter(7.0, unit="1", source="Ishigami & Homma (1990)")
    b = Parameter(0.1, unit="1", source="Ishigami & Homma (1990)")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = np.sin(s.x1) + s.a * np.sin(s.x2) ** 2 + s.b * s.x3 ** 4 * np.sin(s.x1)


def ishigami_indices(a=7.0, b=0.1):
    """Analytic first-order and total Sobol indices of the Ishigami function (x_i ~ U(-pi, pi))."""
    pi = np.pi
    v1 = 0.5 * (1 + b * pi ** 4 / 5) ** 2
    v2 = a ** 2 / 8
    v13 = b ** 2 * pi ** 8 * (1 / 18 - 1 / 50)
    var = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / var, np.array([v1 + v13, v2, v13]) / var


class Linear(Block):
    """y = c1 x1 + c2 x2."""

    x1 = Parameter(0.0, unit="1")
    x2 = Parameter(0.0, unit="1")
    c1 = Parameter(2.0, unit="1")
    c2 = Parameter(-3.0, unit="1")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = s.c1 * s.x1 + s.c2 * s.x2


def lag(K=1.0, tau=1.0):
    """Constant(1) -> FirstOrder(K, tau): y(t) = K (1 - exp(-t/tau))."""
    b = DiagramBuilder("lag")
    b.add("u", Constant(1.0))
    b.add("lag", FirstOrder(), K=K, tau=tau)
    b.connect("u.y", "lag.u")
    return b.build()


class Fragile(Block):
    """y = sqrt(p) (1 + t): NaN for p < 0; raises a model error for p > 5 (a stand-in for a model
    that fails on part of its parameter space). ``delay`` s of wall time per step (slow chunks)."""

    p = Parameter(1.0, unit="1")
    delay = Parameter(0.0, unit="s", min=0.0)
    x = State(0.0, unit="1")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = np.sqrt(s.p) * (1.0 + t)

    def step(self, s, t, h):
        if np.any(s.p > 5.0):
            bad = np.flatnonzero(s.p > 5.0)
            raise SimulationError(f"fragile: p = {s.p[bad[0]]} > 5 in instance {bad[0]}", block="fragile",
                                  port="p", time=t)
        d = float(np.max(s.delay))
        if d > 0:
            time.sleep(d)
        s.x = s.x + h


class KillWorkerOnce:
    """A metric (final ``fragile.y``) that kills the Dask worker process computing it the first time
    (marker file absent); outside a Dask worker it never kills."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __call__(self, result, params):
        try:
            from distributed import get_worker
            get_worker()
            in_worker = True
        except (ImportError, ValueError):
            in_worker = False
        if in_worker:
            try:
                fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass
            else:
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                os._exit(1)          # the worker dies mid-task
        return result.batched("fragile.y")[-1]

    def __repr__(self):
        return "KillWorkerOnce()"
