"""Fused compiled runs: a diagram whose blocks all provide compiled kernels runs as one numba loop.

A block takes part by returning a :class:`FusedKernel` from ``block.fused_kernel(ctx)`` (called
after ``init``, so packed parameters and initial states come from the context), or through an
adapter registered here with :func:`register_kernel` (used for the :mod:`cosim.library` blocks).
The kernel functions are ``numba.njit`` functions on *one instance* ``i`` of whole per-instance
tables (rows are indexed, never sliced: an array view per call costs more than the physics):

* ``output(t, i, X, P, IP, U, Y, yo)`` -- write the flattened outputs of instance ``i`` at time
  ``t`` into ``Y[i, yo:]``;
* ``step(t, h, i, X, P, IP, U, DU)`` -- advance the state row ``X[i]`` from ``t`` over ``h`` with
  the flattened inputs ``U[i]`` (held) and their slopes ``DU[i]`` (linear extrapolation);
* ``event(k, i, X, P, IP)`` (optional) -- the first time event strictly after tick ``k`` (int64),
  or :data:`NO_EVENT`;
* ``output_some(t, i, X, P, IP, U, Y, yo, need)`` (optional) -- ``output`` restricted to the
  output ports whose bit is set in the integer ``need`` (bit j: ``outputs[j]``). The loop calls it
  with a constant ``need`` naming the ports some connection reads, so the compiler drops the rest;
  the full ``output`` runs at the record points, before recording (an output is a function of
  ``t``, the state and the held inputs, which do not change between a block's step and the next
  record point, so the recorded values are those of the block-by-block run).

``X`` (float states), ``P`` (float parameters) and ``IP`` (int64 parameters) are the (n, ...)
tables the block packs; ``U``/``DU``/``Y`` follow the order of the kernel's ``inputs``/``outputs``
(each port flattened). :func:`simulate_fused` initializes through the ordinary :class:`~cosim.engine.Engine`
(so the start is exactly that of a block-by-block run), then replays the Gauss-Seidel master's
schedule -- the fixed grid on integer ticks, steps cut at every announced event and taken
Jacobi-style there, record points, connections held or linearly extrapolated from the last two
samples with the restart after an event -- in one generated, compiled loop, with the same float
operations as the block-by-block run.

What prevents fusion (each a :class:`FusionError` naming the block or connection): a block without
a kernel, a master other than Gauss-Seidel, algebraic loops, exported inputs, connections into a
part of a port, blocks that return early, recorded signals that are not kernel outputs.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
import weakref
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import MicrocosimError, NonFiniteError
from .timebase import to_ticks

log = logging.getLogger("microcosim.fuse")

#: ``event`` return value: no event announced
NO_EVENT = np.iinfo(np.int64).max

__all__ = ["FusedKernel", "FusionError", "NO_EVENT", "register_kernel", "kernel_of", "fusable",
           "simulate_fused"]


class FusionError(MicrocosimError):
    """The diagram cannot run as one compiled loop (the message names the block that prevents it)."""


@dataclass
class FusedKernel:
    """One block's part of a fused loop (see the module docstring for the function signatures)."""

    inputs: tuple[tuple[str, int], ...]      #: (port, flattened size) read by ``step``/``output``
    outputs: tuple[tuple[str, int], ...]     #: (port, flattened size) written by ``output``
    x: np.ndarray                            #: (n, nx) float states after init
    p: np.ndarray                            #: (n, np) float parameters
    ip: np.ndarray                           #: (n, nip) int64 parameters
    output: Callable
    step: Callable | None = None
    event: Callable | None = None
    #: optional ``writeback(ctx, x)``: put the final state back into the context
    writeback: Callable | None = None
    #: optional ``output_some(t, i, X, P, IP, U, Y, yo, need)``: only the ports set in ``need``
    output_some: Callable | None = None
    key: tuple = field(default=())           #: structural options that change the compiled code


_ADAPTERS: dict[type, Callable] = {}
_NOMINAL_STEP: dict = {}      # the run's communication step while kernels are built


def register_kernel(cls: type, factory: Callable) -> None:
    """Fused kernel for blocks of class ``cls`` (exact class) that do not define
    ``fused_kernel``: ``factory(block, ctx) -> FusedKernel | None``."""
    _ADAPTERS[cls] = factory


def kernel_of(block, ctx) -> FusedKernel | None:
    """The block's kernel, or None when it has none."""
    fk = getattr(block, "fused_kernel", None)
    if fk is not None:
        return fk(ctx)
    factory = _ADAPTERS.get(type(block))
    if factory is None:
        _register_library()
        factory = _ADAPTERS.get(type(block))
    return None if factory is None else factory(block, ctx)


def _rows(a, n, width):
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(n, width))
    return a


# ----------------------------------------------------------------------------- library adapters
def _register_library():
    if any(getattr(c, "__module__", "") == "cosim.library" for c in _ADAPTERS):
        return
    from . import fuse_library as k
    from . import library as lib

    def constant(block, s):
        size = math.prod(block.variables["y"].shape)
        if size != math.prod(block.variables["value"].shape):
            return None
        return FusedKernel((), (("y", size),), np.zeros((s.n, 1)), _rows(s.value, s.n, size),
                           np.zeros((s.n, 1), np.int64), k.const_output)

    def gain(block, s):
        size = math.prod(block.variables["u"].shape)
        return FusedKernel((("u", size),), (("y", size),), np.zeros((s.n, 1)), _rows(s.k, s.n, 1),
                           np.zeros((s.n, 1), np.int64), k.gain_output)

    def first_order(block, s):
        p = np.stack([np.broadcast_to(s.K, (s.n,)), np.broadcast_to(s.tau, (s.n,))], axis=1)

        def writeback(ctx, x):
            ctx.x = x[:, 0].copy()
        return FusedKernel((("u", 1),), (("y", 1),), _rows(s.x, s.n, 1), np.ascontiguousarray(p),
                           np.zeros((s.n, 1), np.int64), k.state_output, k.first_order_step,
                           writeback=writeback)

    def state_space(block, s):
        A, B, C, D = block.A, block.B, block.C, block.D
        nx, m = B.shape
        p = C.shape[0]
        H = _NOMINAL_STEP.get("h")
        if H is None:
            return None
        Phi, G0, G1 = block.discretize(H)
        row = np.concatenate([[nx, m, p, to_ticks(H)], Phi.ravel(), G0.ravel(), G1.ravel(),
                              C.T.ravel(), D.T.ravel(), A.ravel(), B.ravel()])
        x = np.asarray(s.x, float).reshape(s.n, nx)
        scalar = isinstance(block, lib.TransferFunction)

        def writeback(ctx, xf):
            ctx.x = xf.copy()
        return FusedKernel((("u", 1 if scalar else m),), (("y", 1 if scalar else p),), x.copy(),
                           np.ascontiguousarray(np.broadcast_to(row, (s.n, row.size))),
                           np.zeros((s.n, 1), np.int64), k.ss_output, k.ss_step, writeback=writeback)

    def sum_(block, s):
        size = int(np.prod(block.variables["y"].shape, dtype=int))
        signs = np.broadcast_to(np.asarray(block.signs, float), (s.n, len(block.signs)))
        return FusedKernel(tuple((name, size) for name in block._names), (("y", size),), np.zeros((s.n, 1)),
                           np.ascontiguousarray(signs), np.full((s.n, 1), size, np.int64), k.sum_output)

    register_kernel(lib.Sum, sum_)
    register_kernel(lib.StateSpace, state_space)
    register_kernel(lib.TransferFunction, state_space)
    register_kernel(lib.Constant, constant)
    register_kernel(lib.Gain, gain)
    register_kernel(lib.FirstOrder, first_order)


# ----------------------------------------------------------------------------- plan
@dataclass
class _Plan:
    names: list            # blocks, diagram order
    kernels: dict          # name -> FusedKernel
    slots: dict            # (block, port) -> (offset, size) in the signal row
    S: int
    pulls: dict            # name -> list of (j, kind, src_slot, scale, offset, hist_index)
    hist: list             # [(block, port)] of linearly extrapolated sources
    step_order: list
    output_plan: list
    gs_final: bool
    lazy: set = field(default_factory=set)   # sinks whose outputs are computed only when recorded
    #: block -> bit mask of its output ports read by connections, for kernels with ``output_some``
    #: whose connections read only some ports (the rest is computed at the record points)
    need: dict = field(default_factory=dict)
    #: (block, port, offset, size) of the output ports some connection reads: the signal row's
    #: start values, taken from the contexts after initialization
    read_ports: tuple = ()
    #: everything :func:`_gen_source` reads, as a hashable key of the compiled loop
    key: "_Key | None" = None


def fusable(system, n: int = 1, values: dict | None = None) -> tuple[bool, str]:
    """(True, "") when ``system`` can run fused, else (False, the reason naming the block)."""
    from .engine import Engine
    from .simulator import _nest_values, as_diagram
    d = as_diagram(system, values)
    try:
        eng = Engine(d, n=n, values=_nest_values(values))
        eng.initialize(0.0)
        _plan(d, eng)
    except FusionError as e:
        return False, str(e)
    return True, ""


class _Key:
    """A hashable tuple that hashes once (a plan's key is looked up at every run)."""

    __slots__ = ("value", "_hash")

    def __init__(self, value: tuple):
        self.value = value
        self._hash = hash(value)

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return self is other or (type(other) is _Key and self._hash == other._hash and self.value == other.value)


#: diagram -> {kernel signatures: _Plan without kernels}: the structure of a fused loop follows
#: from the (immutable) diagram and the kernels' signatures alone, so runs of one diagram share it
#: (decision D28)
_STRUCTURES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _plan(d, eng) -> _Plan:
    from .diagram import Diagram
    if d.loops:
        raise FusionError(f"diagram {d.name!r} has algebraic loops ({d.loop_ports[0]}); fusion needs none")
    if d.exported_inputs:
        raise FusionError(f"diagram {d.name!r} has exported inputs {sorted(d.exported_inputs)}; "
                          f"fusion needs a closed diagram")
    kernels = {}
    for name, blk in d.blocks.items():
        if isinstance(blk, Diagram):
            raise FusionError(f"block {name!r} is a nested diagram; fusion needs a flat diagram")
        if blk.can_return_early:
            raise FusionError(f"block {name!r} ({blk.type_name}) may return early from step; "
                              f"the fused loop cannot roll back")
        k = kernel_of(blk, eng.contexts[name])
        if k is None:
            raise FusionError(f"block {name!r} ({blk.type_name}) provides no compiled kernel "
                              f"(fused_kernel); run it block by block (fuse=False)")
        kernels[name] = k
    signature = tuple((name, k.inputs, k.outputs, k.output, k.output_some, k.step, k.event, k.key)
                      for name, k in kernels.items())
    known = _STRUCTURES.get(d)
    if known is None:
        known = _STRUCTURES[d] = {}
    plan = known.get(signature)
    if plan is None:
        plan = _structure(d, kernels, signature)
        if len(known) >= 16:
            known.clear()
        known[signature] = plan
    run = object.__new__(_Plan)           # a shallow copy with this run's kernels (their arrays)
    run.__dict__.update(plan.__dict__)
    run.kernels = kernels
    return run


def _structure(d, kernels, signature) -> _Plan:
    """The plan of a fused loop from the diagram and its blocks' kernels (``kernels`` only as far
    as ``signature`` -- ports, functions, structural options -- describes them)."""
    slots, S = {}, 0
    for name, k in kernels.items():
        for port, size in k.outputs:
            slots[(name, port)] = (S, size)
            S += size
    hist_index: dict = {}
    pulls = {name: [] for name in d.blocks}
    for name, k in kernels.items():
        j = 0
        offs = {}
        for port, size in k.inputs:
            offs[port] = (j, size)
            j += size
        conns = [c for c in d.connections if c.dst.block == name]
        seen = set()
        for c in conns:
            if c.dst.port in seen:
                raise FusionError(f"input {name}.{c.dst.port} is driven by several connections; "
                                  f"fusion needs one source per input")
            seen.add(c.dst.port)
            if c.dst.port not in offs:
                raise FusionError(f"block {name!r}: connected input {c.dst.port!r} is not an input "
                                  f"of its compiled kernel")
            if c.dst.index is not None:
                raise FusionError(f"connection {c}: fusion does not support connections into part "
                                  f"of a port")
            j0, size = offs[c.dst.port]
            if (c.src.block, c.src.port) not in slots:
                raise FusionError(f"connection {c}: output {c.src.block}.{c.src.port} is not computed "
                                  f"by the kernel of block {c.src.block!r}")
            s0, ssize = slots[(c.src.block, c.src.port)]
            if c.src.index is not None:
                shape = d.blocks[c.src.block].outputs[c.src.port].shape
                flat = np.arange(ssize).reshape(shape)[c.src.index].ravel()
            else:
                flat = np.arange(ssize)
            if flat.size != size:
                raise FusionError(f"connection {c}: {flat.size} source elements for {size} input elements")
            hi = -1
            if c.extrapolation == "linear":
                key = (c.src.block, c.src.port)
                if key not in hist_index:
                    hist_index[key] = len(hist_index)
                hi = hist_index[key]
            elif c.extrapolation != "hold":
                raise FusionError(f"connection {c}: extrapolation {c.extrapolation!r} is not supported")
            simple = c.scale == 1.0 and c.offset == 0.0 and c.src.index is None and hi < 0
            for e in range(size):
                pulls[name].append((j0 + e, "ref" if simple else ("lin" if hi >= 0 else "hold"),
                                    s0 + int(flat[e]), float(c.scale), float(c.offset), hi, int(flat[e])))
    for entry in d.output_plan:
        if entry[0] != "block":
            raise FusionError(f"diagram {d.name!r}: output plan entry {entry!r} is not supported")
    hist = [None] * len(hist_index)
    for key, i in hist_index.items():
        hist[i] = key
    # a block no connection reads from, whose outputs depend on its state only (no feed-through),
    # needs its outputs only where they are recorded (exported outputs included): they are pure
    # functions of (t, state)
    consumed = {c.src.block for c in d.connections}
    lazy = {name for name, blk in d.blocks.items()
            if name not in consumed and all(v.depends_on == () for v in blk.outputs.values())}
    read = {(c.src.block, c.src.port) for c in d.connections}
    need = {}
    for name, k in kernels.items():
        if k.output_some is None or name in lazy:
            continue
        mask = sum(1 << j for j, (port, _) in enumerate(k.outputs) if (name, port) in read)
        if mask != (1 << len(k.outputs)) - 1:
            need[name] = mask
    read_slots = {s for entries in pulls.values() for (_, _, s, *_rest) in entries}
    read_ports = tuple((b, p, o, size) for (b, p), (o, size) in slots.items()
                       if any(o <= s < o + size for s in read_slots))
    names, step_order, output_plan = list(d.blocks), list(d.step_order), [e[1] for e in d.output_plan]
    key = _Key((tuple(names), S, tuple(step_order), tuple(output_plan), bool(d.gs_outputs_final),
                tuple(sorted(lazy)), tuple(sorted(need.items())), tuple(hist), tuple(sorted(slots.items())),
                tuple((nm, tuple(pulls[nm])) for nm in names), signature))
    return _Plan(names, None, slots, S, pulls, hist, step_order, output_plan, bool(d.gs_outputs_final), lazy,
                 need, read_ports, key)


# ----------------------------------------------------------------------------- code generation
def _gen_source(plan: _Plan, rec_slots_len: int) -> str:
    """Python source of the fused loop for this plan (compiled with numba)."""
    idx = {name: i for i, name in enumerate(plan.names)}
    L = []
    w = L.append
    args = ["t_end", "k_end", "H", "k_grid", "k_rec0", "k_rec", "t_eng", "sig", "HT", "HV", "HY0", "HY1",
            "rec_slots", "rec_t", "rec_v", "ev_cache"]
    # the record loop of Simulator.advance_to around Master.advance (GaussSeidel), on ticks
    for name in plan.names:
        b = idx[name]
        args += [f"X{b}", f"P{b}", f"IP{b}", f"U{b}", f"DU{b}"]
    w(f"def fused_loop({', '.join(args)}):")
    # every array argument borrowed (no reference counting inside the loop; see borrow)
    for a in args[7:]:
        w(f"    {a} = borrow({a})")
    w("    n = sig.shape[0]")
    w("    nrec = 0")
    w("    TICK = 1e-12")
    w("    while True:")
    w("        kt_eng = int(math.floor(t_eng / TICK + 0.5))")
    w("        if not (t_eng < t_end and kt_eng < k_end):")
    w("            break")
    w("        kr = kt_eng")
    w("        kr_next = min(k_end, k_rec0 + ((kr - k_rec0) // k_rec + 1) * k_rec)")
    w("        k = kt_eng")
    w("        while k < kr_next:")
    w("            k_on_grid = k_grid + (floordiv_nonneg(k - k_grid, H) + 1) * H")
    w("            k_next = min(kr_next, k_on_grid)")
    # events
    ev_blocks = [name for name in plan.names if plan.kernels[name].event is not None]
    w("            at_event = False")
    if ev_blocks:
        w("            if not (ev_cache[0] <= k and k < ev_cache[1]):")
        w("                e = NO_EVENT")
        for name in ev_blocks:
            b = idx[name]
            w("                for i in range(n):")
            w(f"                    v = EV{b}(k, i, X{b}, P{b}, IP{b})")
            w("                    if v < e:")
            w("                        e = v")
        w("                ev_cache[0] = k")
        w("                ev_cache[1] = e")
        w("            e = ev_cache[1]")
        w("            if e != NO_EVENT and k < e and e <= k_next:")
        w("                k_next = e")
        w("                at_event = True")
    w("            t = k * TICK")
    w("            h = k_next * TICK - t")
    w("            t1 = t + h")

    def pull(name, tv, ind):
        b = idx[name]
        for (j, kind, s, scale, off, hi, e) in plan.pulls[name]:
            if kind == "ref":
                w(f"{ind}for i in range(n):")
                w(f"{ind}    U{b}[i, {j}] = sig[i, {s}]")
            elif kind == "hold":
                w(f"{ind}for i in range(n):")
                w(f"{ind}    U{b}[i, {j}] = sig[i, {s}] * {scale!r} + {off!r}")
            else:
                w(f"{ind}if HV[{hi}, 0] and HT[{hi}, 1] != HT[{hi}, 0]:")
                w(f"{ind}    for i in range(n):")
                w(f"{ind}        dy = (HY1[{hi}, i, {e}] - HY0[{hi}, i, {e}]) / (HT[{hi}, 1] - HT[{hi}, 0])")
                w(f"{ind}        U{b}[i, {j}] = {scale!r} * (HY1[{hi}, i, {e}] + dy * ({tv} - HT[{hi}, 1])) + {off!r}")
                w(f"{ind}        DU{b}[i, {j}] = {scale!r} * dy")
                w(f"{ind}else:")
                w(f"{ind}    for i in range(n):")
                w(f"{ind}        U{b}[i, {j}] = {scale!r} * sig[i, {s}] + {off!r}")
                w(f"{ind}        DU{b}[i, {j}] = 0.0")

    def output(name, tv, ind, force=False, hist=True):
        b = idx[name]
        if name in plan.lazy and not force:
            return
        s0 = min([plan.slots[(name, p)][0] for p, _ in plan.kernels[name].outputs], default=0)
        width = sum(sz for _, sz in plan.kernels[name].outputs)
        if width and name in plan.need and not force:
            if plan.need[name]:
                w(f"{ind}for i in range(n):")
                w(f"{ind}    OUTS{b}({tv}, i, X{b}, P{b}, IP{b}, U{b}, sig, {s0}, {plan.need[name]})")
        elif width:
            w(f"{ind}for i in range(n):")
            w(f"{ind}    OUT{b}({tv}, i, X{b}, P{b}, IP{b}, U{b}, sig, {s0})")
        for hi, (hb, hp) in enumerate(plan.hist):
            if hb != name or not hist:
                continue
            o, sz = plan.slots[(hb, hp)]
            w(f"{ind}if not HV[{hi}, 1] or HT[{hi}, 1] != {tv}:")
            w(f"{ind}    HV[{hi}, 0] = HV[{hi}, 1]")
            w(f"{ind}    HT[{hi}, 0] = HT[{hi}, 1]")
            w(f"{ind}    for i in range(n):")
            w(f"{ind}        for e in range({sz}):")
            w(f"{ind}            HY0[{hi}, i, e] = HY1[{hi}, i, e]")
            w(f"{ind}    HV[{hi}, 1] = True")
            w(f"{ind}    HT[{hi}, 1] = {tv}")
            w(f"{ind}for i in range(n):")
            w(f"{ind}    for e in range({sz}):")
            w(f"{ind}        HY1[{hi}, i, e] = sig[i, {o} + e]")

    def step(name, ind):
        b = idx[name]
        if plan.kernels[name].step is not None:
            w(f"{ind}for i in range(n):")
            w(f"{ind}    ST{b}(t, h, i, X{b}, P{b}, IP{b}, U{b}, DU{b})")

    def gs_step(ind):
        for name in plan.step_order:
            pull(name, "t", ind)
            step(name, ind)
            output(name, "t1", ind)
        if not plan.gs_final:
            for name in plan.output_plan:
                pull(name, "t1", ind)
                output(name, "t1", ind)
        w(f"{ind}pass")

    # Gauss-Seidel step
    w("            if not at_event:")
    gs_step(" " * 16)
    # Jacobi step (at an event)
    w("            else:")
    for name in plan.names:
        pull(name, "t", " " * 16)
    for name in plan.names:
        step(name, " " * 16)
    for name in plan.output_plan:
        pull(name, "t1", " " * 16)
        output(name, "t1", " " * 16)
    for hi in range(len(plan.hist)):
        w(f"                HV[{hi}, 0] = False")
    w("                pass")
    w("            t_eng = t1")
    w("            k = k_next")
    # from a grid point on, plain Gauss-Seidel steps of H follow until the next record point or
    # the step before the next event: no event check, no grid arithmetic per step (the same steps
    # and float operations as above)
    w("            if k == k_on_grid:")
    w("                lim = kr_next")
    if ev_blocks:
        w("                ee = ev_cache[1]")
        w("                if ee != NO_EVENT:")
        w("                    if k >= ee:")        # the next event is not known yet
        w("                        lim = k")
        w("                    elif ee - 1 < lim:")
        w("                        lim = ee - 1")
    w("                while k + H <= lim:")
    w("                    k_next = k + H")
    w("                    t = k * TICK")
    w("                    h = k_next * TICK - t")
    w("                    t1 = t + h")
    gs_step(" " * 20)
    w("                    t_eng = t1")
    w("                    k = k_next")
    # record (outputs of lazy sinks and the ports the steps left out computed here, at the time of
    # the last step's end)
    for name in plan.names:
        if name in plan.lazy or name in plan.need:
            output(name, "t_eng", " " * 8, force=True, hist=False)
    w("        rec_t[nrec] = t_eng")
    w("        for i in range(n):")
    w("            for r in range(rec_slots.shape[0]):")
    w("                rec_v[nrec, i, r] = sig[i, rec_slots[r]]")
    w("        nrec += 1")
    w("    return nrec, t_eng")
    return "\n".join(L) + "\n"


_COMPILED: dict = {}


def _cache_dir():
    from pathlib import Path
    base = os.environ.get("MICROCOSIM_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "microcosim")
    d = Path(base) / "fused"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _sources_digest(funcs) -> str:
    """Hash of the source files that define the kernels (and their sibling modules, which hold the
    functions they call): a changed kernel invalidates the cached compiled loop."""
    import sys
    from pathlib import Path
    files = set()
    for f in funcs.values():
        mod = sys.modules.get(getattr(getattr(f, "py_func", f), "__module__", ""), None)
        path = getattr(mod, "__file__", None)
        if path:
            files.update(Path(path).parent.glob("*.py"))
    h = hashlib.sha1()
    for path in sorted(files):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _load_cached(src, key, funcs, refs):
    """Write the generated loop into the cache directory and import it (numba caches its machine
    code next to it); returns the compiled function."""
    import importlib.util
    digest = _sources_digest(funcs)[:12]
    header = ["import math", "from numba import njit",
              "from cosim.fuse_library import NoAliasCompiler, borrow, floordiv_nonneg",
              f"NO_EVENT = {int(NO_EVENT)}"]
    header += [f"from {m} import {n} as {k}" for k, (m, n) in sorted(refs.items())]
    deco = "@njit(cache=True, pipeline_class=NoAliasCompiler)\n"
    text = "\n".join(header) + "\n\n\n" + src.replace("def fused_loop(", deco + "def fused_loop(", 1)
    path = _cache_dir() / f"fused_{key}_{digest}.py"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        tmp.replace(path)
    import sys
    modname = f"microcosim_fused_{key}_{digest}"
    mod = sys.modules.get(modname)
    if mod is None:
        spec = importlib.util.spec_from_file_location(modname, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[modname] = mod         # numba's cache rebuilds the environment by name
        spec.loader.exec_module(mod)
    return mod.fused_loop


def _compile(plan: _Plan, single: bool = False):
    """The compiled loop for this plan: generated source written to the cache directory (keyed by
    the source and the kernels' source files) and imported, so numba's on-disk cache applies and
    later processes skip the compilation. ``single``: one instance, so every loop over the
    instances has the constant trip count 1 (the compiler then drops it and folds the row index)."""
    import importlib.util
    sig = (single, plan.key)
    fn = _COMPILED.get(sig)
    if fn is not None:
        return fn
    src = _gen_source(plan, 0)
    if single:
        src = src.replace("for i in range(n):", "for i in range(1):")
    funcs = {}
    for b, name in enumerate(plan.names):
        k = plan.kernels[name]
        funcs[f"OUT{b}"] = k.output
        if name in plan.need and plan.need[name]:
            funcs[f"OUTS{b}"] = k.output_some
        if k.step is not None:
            funcs[f"ST{b}"] = k.step
        if k.event is not None:
            funcs[f"EV{b}"] = k.event
    refs = {name: (getattr(getattr(f, "py_func", f), "__module__", None),
                   getattr(getattr(f, "py_func", f), "__name__", None)) for name, f in funcs.items()}
    key = hashlib.sha1((src + repr(sorted(refs.items()))).encode()).hexdigest()[:16]
    fn = _COMPILED.get(key)
    if fn is not None:
        _COMPILED[sig] = fn
        return fn
    importable = all(m and n and getattr(importlib.import_module(m), n, None) is funcs[k]
                     for k, (m, n) in refs.items())
    fn = None
    if importable:
        try:
            fn = _load_cached(src, key, funcs, refs)
        except OSError as e:          # read-only home, full disk: compile in memory
            log.info("fused loop not cached on disk (%s)", e)
    if fn is None:                 # kernels not importable by name, or no cache: compile in memory
        from numba import njit
        from .fuse_library import NoAliasCompiler, borrow, floordiv_nonneg
        ns = {"math": math, "NO_EVENT": NO_EVENT, "floordiv_nonneg": floordiv_nonneg, "borrow": borrow, **funcs}
        exec(compile(src, f"<fused {key}>", "exec"), ns)
        fn = njit(ns["fused_loop"], pipeline_class=NoAliasCompiler)
    _COMPILED[key] = _COMPILED[sig] = fn
    return fn


# ----------------------------------------------------------------------------- run
#: steps of a fused run's first call of the compiled loop; later calls are sized to take about
#: CHUNK_WALL_S each (between calls the run shows progress and can be interrupted, keeping what
#: it computed). A call always ends at a record point, so the schedule is that of one call (D29).
CHUNK_STEPS = 1 << 17
CHUNK_WALL_S = 0.25


def simulate_fused(system, t_end: float, *, step: float, t0: float = 0.0, n: int = 1,
                   values: dict | None = None, record=None, interval: float | None = None,
                   master="gauss-seidel", progress=None):
    """Run ``system`` as one compiled loop with the Gauss-Seidel master's schedule; same arguments
    and :class:`~cosim.recording.Result` as :func:`cosim.simulate`. Raises :class:`FusionError`
    naming the block that prevents fusion. A long run calls the loop in pieces that end at record
    points (a progress bar between them, as :func:`cosim.simulate` shows); an interrupted run
    (``KeyboardInterrupt``) or one that records a non-finite value raises with the result
    computed so far in the error's ``result``."""
    from .engine import Engine
    from .masters import GaussSeidel
    from .recording import Result
    from .simulator import _fp_guard, _nest_values, _progress, as_diagram
    if not (master == "gauss-seidel" or type(master) is GaussSeidel):
        raise FusionError(f"fusion replays the Gauss-Seidel master; got master {master!r}")
    if isinstance(master, GaussSeidel) and master.step is not None:
        step = master.step
    if not step:
        raise FusionError("fusion needs a fixed communication step (step=...)")
    d = as_diagram(system, values)
    eng = Engine(d, n=int(n), values=_nest_values(values))
    GaussSeidel(step=step).configure(eng)
    eng.grid_origin = to_ticks(t0)
    with _fp_guard():
        eng.initialize(t0)
    _NOMINAL_STEP["h"] = float(step)
    try:
        plan = _plan(d, eng)
    finally:
        _NOMINAL_STEP.clear()
    # recorded signals: kernel outputs (block.port) or exported outputs
    if record is None or record == "outputs":
        names = [f"{b}.{p}" for b, blk in d.blocks.items() for p in blk.outputs]
    else:
        names = [record] if isinstance(record, str) else list(record)
    rec_slots, specs = [], []
    for name in names:
        if name in d.exported_outputs:
            ex = d.exported_outputs[name]
            src, var = (ex.src.block, ex.src.port), d.blocks[ex.src.block].outputs[ex.src.port]
            if ex.src.index is not None:
                raise FusionError(f"recorded exported output {name!r} selects part of a port")
        else:
            blk, _, port = name.partition(".")
            src = (blk, port)
            var = d.blocks[blk].variables.get(port) if blk in d.blocks else None
        if src not in plan.slots:
            raise FusionError(f"recorded signal {name!r} is not an output computed by a compiled kernel")
        o, size = plan.slots[src]
        rec_slots.extend(range(o, o + size))
        specs.append((name, var, o, size))
    # signal row from the contexts after initialize: the ports connections read (every other slot
    # is written by its block's output before anything reads it, or only at the record points)
    N = eng.n
    sig = np.zeros((N, max(plan.S, 1)))
    for b, p, o, size in plan.read_ports:
        sig[:, o:o + size] = np.asarray(eng.contexts[b].__dict__[p], float).reshape(N, size)
    nh = len(plan.hist)
    maxsz = max([plan.slots[k][1] for k in plan.hist], default=1)
    HT = np.zeros((max(nh, 1), 2))
    HV = np.zeros((max(nh, 1), 2), np.bool_)
    HY0 = np.zeros((max(nh, 1), N, maxsz))
    HY1 = np.zeros((max(nh, 1), N, maxsz))
    for i, key in enumerate(plan.hist):
        hh = eng._hist.get(key)
        size = plan.slots[key][1]
        if hh is None:
            continue
        if hh[0] is not None:
            HV[i, 0] = True
            HT[i, 0] = hh[0]
            HY0[i, :, :size] = np.asarray(hh[1], float).reshape(N, size)
        if hh[2] is not None:
            HV[i, 1] = True
            HT[i, 1] = hh[2]
            HY1[i, :, :size] = np.asarray(hh[3], float).reshape(N, size)
    # inputs: unconnected ones keep their context values
    arrays = []
    for name in plan.names:
        k = plan.kernels[name]
        ctx = eng.contexts[name].__dict__
        nu = sum(sz for _, sz in k.inputs)
        U = np.zeros((N, max(nu, 1)))
        j = 0
        for port, size in k.inputs:
            U[:, j:j + size] = np.asarray(ctx[port], float).reshape(N, size)
            j += size
        # copies: the loop is compiled with every array argument marked as not overlapping any other
        # (NoAliasCompiler), so no two arguments may share memory, whatever a kernel packed
        arrays += [np.array(k.x, dtype=np.float64, order="C"), np.array(k.p, dtype=np.float64, order="C"),
                   np.array(k.ip, dtype=np.int64, order="C"), U, np.zeros_like(U)]
    fn = _compile(plan, single=N == 1)
    k0, k_end, H = to_ticks(t0), to_ticks(t_end), to_ticks(step)
    span = max(t_end - t0, 1e-300)
    k_rec = to_ticks(interval if interval else span / 1000.0)
    if k_rec <= 0 or H <= 0:
        raise FusionError(f"step {step!r} and record interval {interval!r} must be at least one tick")
    n_rec = (k_end - k0) // k_rec + 2
    rec_t = np.zeros(n_rec)
    rec_v = np.zeros((n_rec, N, max(len(rec_slots), 1)))
    ev_cache = np.array([1, 0], np.int64)
    first = [np.array(eng.contexts[s[0].partition('.')[0]].__dict__[s[0].partition('.')[2]]
                      if s[0] not in d.exported_outputs else eng.exported_output(s[0]), float) for s in specs]
    t_first = eng.t
    units = {s[0]: (s[1].unit if s[1] is not None else "1") for s in specs}

    def result(nrec):
        """The run's result with its first ``nrec`` record points (the states written back)."""
        for b, name in enumerate(plan.names):        # final states back into the contexts
            k = plan.kernels[name]
            if k.writeback is not None:
                k.writeback(eng.contexts[name], arrays[5 * b])
        signals = {}
        c0 = 0
        for j, (name, var, o, size) in enumerate(specs):
            vals = rec_v[:nrec, :, c0:c0 + size].reshape((nrec, N) + tuple(var.shape))
            signals[name] = np.concatenate([first[j].reshape((1, N) + tuple(var.shape)), vals], axis=0)
            c0 += size
        t_all = np.concatenate([np.array([t_first]), rec_t[:nrec]])
        return Result(t_all, signals, units, N, {"diagram": d.name, "master": "gauss-seidel", "n": N,
                                                 "fused": True})

    slots = np.asarray(rec_slots, np.int64)
    nrec, t_eng, k_at = 0, float(eng.t), k0
    per_call = max(1, CHUNK_STEPS * H // k_rec)          # record intervals in the first call
    bar = _progress(progress, t_end - t0) if (k_end - k0) // H > CHUNK_STEPS else None
    try:
        while True:
            k_stop = min(k_end, k0 + ((k_at - k0) // k_rec + per_call) * k_rec)
            w0 = time.perf_counter()
            got, t_eng = fn(float(t_end), k_stop, H, k0, k0, k_rec, t_eng, sig, HT, HV, HY0, HY1,
                            slots, rec_t[nrec:], rec_v[nrec:], ev_cache, *arrays)
            nrec += got
            if bar is not None:
                bar.update((k_stop - k_at) * 1e-12)
            if k_stop >= k_end or got == 0:
                break
            # the next call sized to take about CHUNK_WALL_S (at most 8 times this one)
            wall = max(time.perf_counter() - w0, 1e-6)
            per_call = max(1, min(8 * per_call, int(per_call * CHUNK_WALL_S / wall)))
            k_at = k_stop
    except KeyboardInterrupt as exc:
        exc.result = result(nrec)
        raise
    finally:
        if bar is not None:
            bar.close()
    if nrec and not np.isfinite(rec_v[:nrec]).all():
        bad = np.argwhere(~np.isfinite(rec_v[:nrec]))[0]
        slot = rec_slots[bad[2]]
        name = next(s[0] for s in specs if s[2] <= slot < s[2] + s[3])
        err = NonFiniteError(f"non-finite value in recorded signal {name} at t={rec_t[bad[0]]:.12g} s, "
                             f"instance {int(bad[1])} (fused run)", block=name.partition(".")[0],
                             port=name.partition(".")[2], time=float(rec_t[bad[0]]))
        err.result = result(int(bad[0]))                 # the record points before it
        raise err
    return result(nrec)
