"""Blocks whose equations are given symbolically (CasADi), so they can be exported as native FMUs.

::

    b = SymbolicBlock("ball")
    h = b.state("h", 1.0, "m", "height")
    v = b.state("v", 0.0, "m/s", "velocity")
    g = b.parameter("g", 9.81, "m/s^2", "gravity")
    e = b.parameter("e", 0.8, "1", "restitution", min=0.0, max=1.0)
    F = b.input("F", 0.0, "m/s^2", "extra acceleration")
    b.der(h, v)
    b.der(v, -g + F)
    b.out("height", h, "m")
    b.event(h, reset={v: -e * v}, direction=-1)      # state event: h crosses 0 downwards

Numerics (identical in Python and in the generated C of :mod:`fmus.native`): each communication
step of length ``h`` is split into ``N = max(1, ceil(h / max_substep))`` classical RK4 substeps with
the inputs held. After each substep the event indicators are compared with their values at the
substep start; a crossing in the indicator's ``direction`` is located by 60 bisections of the RK4
substep length, the state is advanced to the crossing, the reset map is applied and the rest of the
substep is integrated (repeatedly, up to 100 events per substep). For dynamics that are polynomials
of degree <= 4 in time over a substep (e.g. the bouncing ball), RK4 is exact.

``y = g(x, u, p)`` outputs may depend on inputs directly; ``depends_on`` is derived from the
expression's structure (CasADi ``depends_on``).
"""

from __future__ import annotations

import math

import numpy as np

from cosim.block import Block
from cosim.variables import Input, Output, Parameter, State

EVENT_BISECTIONS = 60
MAX_EVENTS_PER_SUBSTEP = 100


class SymbolicBlock(Block):
    """A block defined by CasADi SX expressions x' = f(x, u, p), y = g(x, u, p), with optional
    state events (indicator z(x, u, p), reset x+ = r(x, u, p))."""

    def __init__(self, name: str, *, max_substep: float | None = None, substeps: int = 1,
                 description: str = ""):
        import casadi as ca
        self._ca = ca
        self.name = name
        self.description = description
        self.max_substep = max_substep
        self.substeps = int(substeps)
        self._syms = {"x": [], "u": [], "p": []}      # (name, SX)
        self._der: dict[str, object] = {}
        self._outs: list[tuple[str, object]] = []
        self._events: list[tuple[object, dict, int]] = []
        self._funcs = None
        self._out_meta: dict = {}
        self._maps: dict = {}

    def __getstate__(self):
        """Pickle support: CasADi expressions travel as one serialized Function of all symbols."""
        ca = self._ca
        syms = [s for k in ("x", "u", "p") for _, s in self._syms[k]]
        der_names = list(self._der)
        exprs = [self._der[n] for n in der_names] + [e for _, e in self._outs]
        ev_meta = []
        for z, reset, direction in self._events:
            exprs.append(z)
            keys = list(reset)
            exprs += [reset[k] for k in keys]
            ev_meta.append((keys, direction))
        fn = ca.Function("symbolic_block", syms, exprs)
        d = {k: v for k, v in self.__dict__.items()
             if k not in ("_ca", "_syms", "_der", "_outs", "_events", "_funcs", "_maps")}
        d["_pickled"] = dict(blob=fn.serialize(), names={k: [n for n, _ in v] for k, v in self._syms.items()},
                             der=der_names, outs=[n for n, _ in self._outs], events=ev_meta)
        return d

    def __setstate__(self, d):
        import casadi as ca
        pk = d.pop("_pickled")
        self.__dict__.update(d)
        self._ca = ca
        self._syms = {k: [(n, ca.SX.sym(n)) for n in names] for k, names in pk["names"].items()}
        fn = ca.Function.deserialize(pk["blob"])
        syms = [s for k in ("x", "u", "p") for _, s in self._syms[k]]
        res = fn.call(syms)
        res = list(res) if isinstance(res, (list, tuple)) else [res]
        i = 0
        self._der = {}
        for n in pk["der"]:
            self._der[n] = res[i]
            i += 1
        self._outs = []
        for n in pk["outs"]:
            self._outs.append((n, res[i]))
            i += 1
        self._events = []
        for keys, direction in pk["events"]:
            z = res[i]
            i += 1
            reset = {}
            for k in keys:
                reset[k] = res[i]
                i += 1
            self._events.append((z, reset, direction))
        self._funcs = None
        self._maps = {}

    # ------------------------------------------------------------------ declaration
    def _new(self, kind, name, var):
        if self._funcs is not None:
            raise RuntimeError(f"SymbolicBlock {self.name!r}: cannot add {name!r} after the block was used")
        if name in self.variables:
            raise ValueError(f"SymbolicBlock {self.name!r}: duplicate variable {name!r}")
        self.declare(name, var)
        sym = self._ca.SX.sym(name)
        self._syms[kind].append((name, sym))
        return sym

    def state(self, name, start=0.0, unit="1", description="", **kw):
        return self._new("x", name, State(float(start), unit=unit, description=description, **kw))

    def input(self, name, start=0.0, unit="1", description="", **kw):
        return self._new("u", name, Input(float(start), unit=unit, description=description, **kw))

    def parameter(self, name, start=0.0, unit="1", description="", *, min=None, max=None,
                  variability="fixed", source=""):
        return self._new("p", name, Parameter(float(start), unit=unit, min=min, max=max,
                                              description=description, variability=variability,
                                              source=source))

    def der(self, state, expr):
        name = self._name_of(state, "x")
        self._der[name] = self._ca.SX(expr)

    def out(self, name, expr, unit="1", description=""):
        """Declare output ``name = expr`` (x, u, p expressions; feed-through derived from it)."""
        self._outs.append((name, self._ca.SX(expr)))
        # provisional declaration; depends_on fixed at build
        self.declare(name, Output(unit=unit, description=description, depends_on=()))
        self._out_meta[name] = (unit, description)

    def event(self, indicator, reset: dict, direction: int = -1):
        """State event when ``indicator`` crosses zero (``direction`` -1 falling, +1 rising, 0 both);
        ``reset`` maps state symbols to their new values (others keep theirs)."""
        if direction not in (-1, 0, 1):
            raise ValueError("direction must be -1, 0 or +1")
        r = {self._name_of(k, "x"): self._ca.SX(v) for k, v in reset.items()}
        self._events.append((self._ca.SX(indicator), r, int(direction)))

    def _name_of(self, sym, kind):
        for n, s in self._syms[kind]:
            if s is sym or (hasattr(sym, "name") and str(sym) == n):
                return n
        raise ValueError(f"{sym!r} is not a {dict(x='state', u='input', p='parameter')[kind]} of {self.name!r}")

    # ------------------------------------------------------------------ compiled functions
    @property
    def funcs(self):
        """CasADi functions f(x,u,p)->xdot, g->y, z->indicators, r_i->x+ (built once)."""
        if self._funcs is None:
            ca = self._ca
            X = ca.vertcat(*[s for _, s in self._syms["x"]]) if self._syms["x"] else ca.SX(0, 1)
            U = ca.vertcat(*[s for _, s in self._syms["u"]]) if self._syms["u"] else ca.SX(0, 1)
            P = ca.vertcat(*[s for _, s in self._syms["p"]]) if self._syms["p"] else ca.SX(0, 1)
            xdot = [self._der.get(n, ca.SX(0)) for n, _ in self._syms["x"]]
            missing = [n for n, _ in self._syms["x"] if n not in self._der]
            if missing:
                raise ValueError(f"SymbolicBlock {self.name!r}: no derivative given for state(s) {missing}")
            F = ca.Function("f", [X, U, P], [ca.vertcat(*xdot) if xdot else ca.SX(0, 1)])
            Y = ca.vertcat(*[e for _, e in self._outs]) if self._outs else ca.SX(0, 1)
            G = ca.Function("g", [X, U, P], [Y])
            Z = ca.vertcat(*[e for e, _, _ in self._events]) if self._events else ca.SX(0, 1)
            Zf = ca.Function("z", [X, U, P], [Z])
            R = []
            for i, (_, reset, _) in enumerate(self._events):
                xr = [reset.get(n, s) for n, s in self._syms["x"]]
                R.append(ca.Function(f"r{i}", [X, U, P], [ca.vertcat(*xr)]))
            # output dependencies on inputs
            unames = [n for n, _ in self._syms["u"]]
            for name, expr in self._outs:
                deps = tuple(n for n, s in self._syms["u"] if ca.depends_on(expr, s))
                unit, desc = self._out_meta[name]
                self.declare(name, Output(unit=unit, description=desc, depends_on=deps))
            self._funcs = {"f": F, "g": G, "z": Zf, "r": R, "X": X, "U": U, "P": P, "unames": unames}
            self._maps = {}
        return self._funcs

    def _mapped(self, key, n):
        f = self.funcs
        k = (key, n)
        m = self._maps.get(k)
        if m is None:
            m = (f[key] if n == 1 else f[key].map(n))
            self._maps[k] = m
        return m

    @property
    def names(self):
        return {k: [n for n, _ in v] for k, v in self._syms.items()}

    def feedthrough(self):
        self.funcs
        return super().feedthrough()

    @property
    def outputs(self):
        if self._funcs is None and self._outs:
            self.funcs
        return super().outputs

    # ------------------------------------------------------------------ numerics
    def _stack(self, s, kind):
        names = self.names[kind]
        if not names:
            return np.zeros((0, s.n))
        d = s.__dict__
        return np.stack([np.asarray(d[n], float) for n in names])   # (k, n)

    def _eval(self, key, n, X, U, P):
        out = self._mapped(key, n)(X, U, P)
        return np.asarray(out, float).reshape(-1, n)

    def _rk4(self, n, X, U, P, dt):
        k1 = self._eval("f", n, X, U, P)
        k2 = self._eval("f", n, X + 0.5 * dt * k1, U, P)
        k3 = self._eval("f", n, X + 0.5 * dt * k2, U, P)
        k4 = self._eval("f", n, X + dt * k3, U, P)
        return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def n_substeps(self, h: float) -> int:
        if self.max_substep:
            return max(1, int(math.ceil(h / self.max_substep - 1e-9)))
        return max(1, self.substeps)

    @staticmethod
    def _crossed(direction, z0, z1):
        if direction < 0:
            return z0 > 0.0 and z1 <= 0.0
        if direction > 0:
            return z0 < 0.0 and z1 >= 0.0
        return (z0 > 0.0 and z1 <= 0.0) or (z0 < 0.0 and z1 >= 0.0)

    def _substep_events(self, x, u, p, dt):
        """One substep of one instance with event location (the algorithm the C code repeats)."""
        F = self.funcs
        rem = dt
        for _ in range(MAX_EVENTS_PER_SUBSTEP):
            x1 = self._rk4(1, x, u, p, rem)
            z0 = self._eval("z", 1, x, u, p)[:, 0]
            z1 = self._eval("z", 1, x1, u, p)[:, 0]
            best, tbest = -1, rem
            for i, (_, _, direction) in enumerate(self._events):
                if self._crossed(direction, z0[i], z1[i]):
                    lo, hi = 0.0, rem
                    for _ in range(EVENT_BISECTIONS):
                        mid = 0.5 * (lo + hi)
                        zm = self._eval("z", 1, self._rk4(1, x, u, p, mid), u, p)[i, 0]
                        if self._crossed(direction, z0[i], zm):
                            hi = mid
                        else:
                            lo = mid
                    if best < 0 or hi < tbest:
                        best, tbest = i, hi
            if best < 0:
                return x1
            xe = self._rk4(1, x, u, p, tbest)
            x = np.asarray(F["r"][best](xe, u, p), float).reshape(-1, 1)
            rem = rem - tbest
            if rem <= 0.0:
                return x
        return x

    def create_context(self, n=1, path=None, **values):
        self.funcs
        return super().create_context(n, path, **values)

    def output(self, s, t):
        if not self._outs:
            return
        Y = self._eval("g", s.n, self._stack(s, "x"), self._stack(s, "u"), self._stack(s, "p"))
        d = s.__dict__
        for k, (name, _) in enumerate(self._outs):
            d[name] = Y[k].copy()

    def step(self, s, t, h):
        X, U, P = self._stack(s, "x"), self._stack(s, "u"), self._stack(s, "p")
        n = s.n
        N = self.n_substeps(h)
        dt = h / N
        for _ in range(N):
            if not self._events:
                X = self._rk4(n, X, U, P, dt)
                continue
            X1 = self._rk4(n, X, U, P, dt)
            Z0 = self._eval("z", n, X, U, P)
            Z1 = self._eval("z", n, X1, U, P)
            for j in range(n):
                if any(self._crossed(dr, Z0[i, j], Z1[i, j]) for i, (_, _, dr) in enumerate(self._events)):
                    X1[:, j:j + 1] = self._substep_events(X[:, j:j + 1], U[:, j:j + 1], P[:, j:j + 1], dt)
            X = X1
        for k, name in enumerate(self.names["x"]):
            s.__dict__[name] = X[k].copy()
