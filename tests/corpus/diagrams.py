"""Small diagrams for the bad-input corpus (tests/test_bad_inputs.py): ``microcosim run
tests/corpus/diagrams.py:<name>``."""

import time

import numpy as np

from cosim import Block, DiagramBuilder, Input, Output, Parameter, State
from cosim.library import Constant, FirstOrder


class Counter(Block):
    """x advances by h each step; ``reps`` is an integer parameter; ``wall`` outputs the wall-clock
    time of the last step; ``pause`` sleeps that long per step (for signal tests)."""

    reps = Parameter(3, unit="1", type="int", min=1, max=10)
    pause = Parameter(0.0, unit="s", min=0.0)
    crash_at = Parameter(1e9, unit="s")
    x = State(0.0, unit="s")
    y = Output(unit="s", depends_on=())
    wall = Output(unit="s", depends_on=())

    def output(self, s, t):
        s.y = s.x.copy()
        s.wall = np.full(s.n, time.time())

    def step(self, s, t, h):
        if t >= float(np.min(s.crash_at)):
            raise RuntimeError("simulated hardware fault")
        if float(np.max(s.pause)) > 0:
            time.sleep(float(np.max(s.pause)))
        s.x = s.x + h


class BadInit(Block):
    """output() fails at initialization (a division by a zero parameter)."""

    m = Parameter(0.0, unit="kg")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = 1.0 / float(s.m[0]) + np.zeros(s.n)


def lag():
    b = DiagramBuilder("lag")
    b.add("c", Constant(2.0, unit="W"))
    b.add("f", FirstOrder(unit_in="W", unit_out="K"), tau=0.1, K=3.0)
    b.connect("c.y", "f.u")
    return b.build()


def counter():
    b = DiagramBuilder("counter")
    b.add("k", Counter())
    return b.build()


def bad_init():
    b = DiagramBuilder("bad_init")
    b.add("k", Counter())
    b.add("bad", BadInit())
    return b.build()


class Unused(Block):
    u = Input(0.0, unit="1")


NOT_A_DIAGRAM = 42
