"""A diagram of symbolic blocks composed into ONE :class:`~fmus.symbolic.SymbolicBlock` (one ODE),
so it exports as one native FMU (:func:`fmus.native.export_native` accepts the diagram directly).

::

    b = DiagramBuilder("heat_eta")
    b.add("heat", OptoThermalLumped(input="P"))
    b.add("eta", ETA())
    b.connect("heat.dT", "eta.dT")
    b.export_input("P", "heat.P")
    b.export_output("d", "eta.d")
    fused = compose(b.build(), max_substep=2e-8)      # states heat.x, eta.x, eta.v; input P; output d
    export_native(b.build(), "heat_eta.fmu", max_substep=2e-8)   # RK4 below the ETA period (f_n ~ 290 kHz)

Every block must be symbolic: a :class:`SymbolicBlock`, or a block with a symbolic form (its
``casadi_dynamics()`` or a form registered under the ``microcosim.symbolic`` entry point, e.g.
the physics blocks of ``plants.symbolic``; found by :func:`cosim.ident.greybox.symbolic_dynamics`).

The composition:

* states and parameters keep their block's name as prefix (``"heat.x"``, ``"eta.zeta"``, the
  diagram's own ``"blk.param"`` names), with the diagram's values as start values;
* the diagram's exported inputs stay inputs (one per exported input, feeding all its targets);
  every connection ``dst = scale * src + offset`` is substituted, so a block input becomes an
  expression of the other blocks' states, parameters and the exported inputs; an input neither
  connected nor exported is the constant start value it holds in the diagram;
* an algebraic loop (an output that depends on itself through direct feed-through) is refused with
  an :class:`~fmus.safety.FmuError` naming the cycle;
* each block's state events are kept (indicator and reset substituted the same way);
* the diagram's exported outputs are the outputs (``outputs="all"`` adds every block output as
  ``"blk.out"``).

Numerics: the composite is one ODE integrated by the RK4 substeps of :mod:`fmus.symbolic` (all
blocks advance together, inputs between blocks are exact at every RK4 stage). A block diagram run
by a Gauss-Seidel master instead holds each connection over a communication step, so the two
agree only as the step goes to zero; the composite in-process block and its FMU agree to rounding.
"""

from __future__ import annotations

import numpy as np

from cosim.diagram import Diagram

from .safety import FmuError
from .symbolic import SymbolicBlock


def symbolic_of(block, name: str = "block", values: dict | None = None) -> SymbolicBlock:
    """``block`` as a :class:`SymbolicBlock`: itself, or a new one filled from its symbolic form
    (every scalar float parameter with its value -- ``values`` override -- unit, bounds and
    source; states with their start values; inputs; derivatives and outputs)."""
    if isinstance(block, SymbolicBlock):
        return block
    from cosim.ident.greybox import symbolic_dynamics
    form = symbolic_dynamics(block)
    if form is None:
        raise FmuError(f"block {name!r} ({type(block).__name__}) is not symbolic: a diagram exports as one "
                       f"native FMU only when every block is a SymbolicBlock or has a symbolic form "
                       f"(casadi_dynamics() or a 'microcosim.symbolic' registration); use export_python")
    import casadi as ca
    values = dict(values or {})
    sb = SymbolicBlock(name, description=f"symbolic form of {type(block).__name__}")
    p = {}
    for pname, var in block.parameters.items():
        if var.type != "float" or var.shape != ():
            continue
        start = float(np.asarray(values.pop(pname, var.start), float))
        p[pname] = sb.parameter(pname, start, var.unit or "1", var.description or "", min=var.min, max=var.max,
                                variability=var.variability if var.variability in ("fixed", "tunable") else "fixed",
                                source=getattr(var, "source", "") or "")
    x0 = form.x0 if form.x0 is not None else np.zeros(len(form.states))
    v = block.variables
    xs = [sb.state(n, float(x), v[n].unit or "1", v[n].description or "") if n in v else sb.state(n, float(x))
          for n, x in zip(form.states, x0)]
    us = [sb.input(n, float(np.asarray(v[n].start if v[n].start is not None else 0.0, float)),
                   v[n].unit or "1", v[n].description or "") for n in form.inputs]
    X = ca.vertcat(*xs) if xs else ca.SX(0, 1)
    U = ca.vertcat(*us) if us else ca.SX(0, 1)
    xdot = form.ode(X, U, p)
    for i, xi in enumerate(xs):
        sb.der(xi, xdot[i])
    for oname, expr in form.output(X, U, p).items():
        var = v.get(oname)
        sb.out(oname, expr, (var.unit if var is not None else "1") or "1",
               (var.description if var is not None else "") or "")
    return sb


def compose(diagram: Diagram, *, name: str | None = None, max_substep: float | None = None,
            substeps: int | None = None, outputs: str = "exported") -> SymbolicBlock:
    """The diagram's blocks and connections as one :class:`SymbolicBlock` (see the module text).

    ``max_substep`` / ``substeps``: the composite's RK4 substeps (default: the smallest
    ``max_substep`` of the blocks, else the largest ``substeps``)."""
    import casadi as ca
    if not isinstance(diagram, Diagram):
        raise FmuError(f"compose needs a cosim Diagram, got {type(diagram).__name__}")
    if outputs not in ("exported", "all"):
        raise ValueError(f"outputs must be 'exported' or 'all', got {outputs!r}")
    subs: dict[str, SymbolicBlock] = {}
    for bn, blk in diagram.blocks.items():
        if isinstance(blk, Diagram):
            sb = compose(blk, name=bn, outputs="exported")
        else:
            sb = symbolic_of(blk, bn, {k: v for k, v in diagram.values.get(bn, {}).items()
                                       if k in blk.parameters})
        sb.funcs   # outputs' depends_on
        subs[bn] = sb
    steps = [s.max_substep for s in subs.values() if s.max_substep]
    comp = SymbolicBlock(name or diagram.name, description=getattr(diagram, "description", "") or
                         f"diagram {diagram.name!r} composed into one ODE ({', '.join(subs)})",
                         max_substep=max_substep if max_substep is not None else (min(steps) if steps else None),
                         substeps=substeps if substeps is not None else max([s.substeps for s in subs.values()] or [1]))
    dvals = diagram.values
    sym: dict[tuple[str, str], object] = {}      # (block, x/p name) -> composite symbol
    for bn, sb in subs.items():
        v = sb.variables
        for n in sb.names["x"]:
            var = v[n]
            sym[bn, n] = comp.state(f"{bn}.{n}", float(np.asarray(dvals.get(bn, {}).get(n, var.start), float)),
                                    var.unit, var.description)
    for bn, sb in subs.items():
        v = sb.variables
        for n in sb.names["p"]:
            var = v[n]
            start = diagram.variables[f"{bn}.{n}"].start if f"{bn}.{n}" in diagram.variables else var.start
            sym[bn, n] = comp.parameter(f"{bn}.{n}", float(np.asarray(start, float)), var.unit, var.description,
                                        min=var.min, max=var.max, variability=var.variability
                                        if var.variability in ("fixed", "tunable") else "fixed",
                                        source=var.source)
    feeds: dict[tuple[str, str], object] = {}    # (block, input) -> what feeds it
    for ex in diagram.exported_inputs.values():
        u = comp.input(ex.name, float(np.asarray(ex.var.start if ex.var.start is not None else 0.0, float)),
                       ex.var.unit, ex.var.description)
        for ref in ex.targets:
            _scalar(ref, subs)
            feeds[ref.block, ref.port] = ("exported", u)
    for c in diagram.connections:
        _scalar(c.src, subs)
        _scalar(c.dst, subs)
        if c.broadcast:
            raise FmuError(f"compose: connection {c} broadcasts; symbolic blocks have scalar ports only")
        feeds[c.dst.block, c.dst.port] = ("conn", c)
    out_memo: dict[tuple[str, str], object] = {}
    in_memo: dict[tuple[str, str], object] = {}
    visiting: list[tuple[str, str]] = []

    def input_expr(bn, un):
        key = (bn, un)
        if key in in_memo:
            return in_memo[key]
        f = feeds.get(key)
        if f is None:
            e = ca.SX(float(np.asarray(subs[bn].variables[un].start, float)))
        elif f[0] == "exported":
            e = f[1]
        else:
            c = f[1]
            e = c.scale * output_expr(c.src.block, c.src.port, via=key) + c.offset
        in_memo[key] = e
        return e

    def substitute(bn, expr, needed_inputs):
        sb = subs[bn]
        old, new = [], []
        for n, s in sb._syms["x"] + sb._syms["p"]:
            old.append(s)
            new.append(sym[bn, n])
        for n, s in sb._syms["u"]:
            if n in needed_inputs:
                old.append(s)
                new.append(input_expr(bn, n))
        if not old:
            return expr
        return ca.substitute(ca.SX(expr), ca.vertcat(*old), ca.vertcat(*new))

    def output_expr(bn, yn, via=None):
        key = (bn, yn)
        if key in out_memo:
            return out_memo[key]
        if key in visiting:
            cyc = visiting[visiting.index(key):] + [key]
            raise FmuError(f"compose: algebraic loop in diagram {diagram.name!r}: "
                           + " -> ".join(f"{b}.{p}" for b, p in cyc)
                           + " (outputs that depend on themselves through direct feed-through cannot be "
                             "composed into one explicit ODE; break the loop with a state)")
        visiting.append(key)
        sb = subs[bn]
        expr = dict(sb._outs)[yn]
        deps = sb.variables[yn].depends_on or ()
        e = substitute(bn, expr, set(deps))
        visiting.pop()
        out_memo[key] = e
        return e

    for bn, sb in subs.items():
        allu = set(sb.names["u"])
        for n in sb.names["x"]:
            comp.der(sym[bn, n], substitute(bn, sb._der[n], allu))
        for z, reset, direction in sb._events:
            comp.event(substitute(bn, z, allu), reset={sym[bn, k]: substitute(bn, r, allu) for k, r in reset.items()},
                       direction=direction)
    for ex in diagram.exported_outputs.values():
        _scalar(ex.src, subs)
        var = ex.var
        comp.out(ex.name, output_expr(ex.src.block, ex.src.port), var.unit, var.description)
    if outputs == "all":
        for bn, sb in subs.items():
            for yn, _ in sb._outs:
                var = sb.variables[yn]
                comp.out(f"{bn}.{yn}", output_expr(bn, yn), var.unit, var.description)
    comp.funcs
    return comp


def _scalar(ref, subs):
    if ref.block not in subs:
        raise FmuError(f"compose: no block {ref.block!r}")
    if ref.index not in (None, (0,)):
        raise FmuError(f"compose: indexed port {ref}: symbolic blocks have scalar ports only")
    if ref.port not in subs[ref.block].variables:
        raise FmuError(f"compose: block {ref.block!r} (symbolic form) has no port {ref.port!r}")
