"""A study: one declarative object for a parameter sweep or Monte Carlo of a microcosim system.

::

    from cosim.study import Study, Uniform, Rate
    study = Study("chevbot_2d", {"mu_s": Uniform(0.1, 0.3, target="body.mu_s", shape=(3,))},
                  method="random", n=1000, seed=1, duration=2e-3,
                  derived={"body.mu_d": "0.9 * mu_s"},
                  metrics={"dx": Delta("body.x", scale=1e6)})
    run = study.run("results/friction")          # or study.run(..., cluster="local:2")
    frame = run.load()                            # one row per variant

The same study as TOML (``microcosim sweep study.toml``)::

    name = "chevbot_2d_friction"
    system = "chevbot_2d"          # a registered system, "package.module:factory" or "file.py:factory"
    method = "random"
    n = 1000
    seed = 1
    duration = 2e-3
    [parameters.mu_s]
    target = "body.mu_s"
    uniform = [0.1, 0.3]
    shape = [3]
    [derived]
    "body.mu_d" = "0.9 * mu_s"
    [metrics]
    dx = { delta = "body.x", scale = 1e6 }

``system`` is resolved when the study runs (in each worker process), never imported by cosim
itself: a registered name (:func:`cosim.registry.get_system`, whose duration, step and master are
the defaults), a ``module:attr`` / ``file.py:attr`` reference, or a Block, Diagram or factory
object. ``options`` are keyword arguments of the factory; ``values`` fixed values for every
variant; ``derived`` values computed from each variant's parameters; ``seed_target`` a
``block.variable`` that receives each variant's own seed (e.g. a noise generator's seed).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from . import expressions
from .design import METHODS, Design, variant_seeds
from .metrics import Function, callable_name, metric_from_dict, resolve_callable
from .params import param_from_dict

DEFAULT_CHUNK = 256


class StudyError(ParameterError):
    """A study definition that cannot run (names the field and the offending value)."""


def _system_name(system) -> str:
    if isinstance(system, str):
        return system
    name = getattr(system, "name", None)
    if isinstance(name, str) and name:
        return f"<{type(system).__name__} {name}>"
    return callable_name(system)


@dataclass
class Study:
    """A parameter sweep / Monte Carlo definition (see the module docstring)."""

    system: object
    parameters: dict = field(default_factory=dict)
    method: str = "grid"
    n: int | None = None
    seed: int = 0
    duration: float | None = None
    step: float | None = None
    master: str | None = None
    metrics: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    derived: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    interval: float | None = None
    chunk_size: int | None = None
    seed_target: str | None = None
    use_system_values: bool = True
    check_finite: bool = True
    second_order: bool = True
    morris_levels: int = 4
    name: str | None = None
    record: list | None = None

    def __post_init__(self):
        self.parameters = {str(k): param_from_dict(k, v) for k, v in dict(self.parameters).items()}
        self.metrics = {str(k): metric_from_dict(k, v) for k, v in dict(self.metrics).items()}
        if not self.metrics:
            raise StudyError("a study needs at least one metric (e.g. metrics={'x': Final('body.x')})")
        if self.method not in METHODS:
            raise StudyError(f"study method {self.method!r} unknown; choose one of {', '.join(METHODS)}")
        for k in self.parameters:
            if k in ("variant", "seed", "status", "error") or k in self.metrics:
                raise StudyError(f"parameter name {k!r} clashes with a reserved or metric column name")
        names = set(self.parameters) | {"seed", "variant"}
        for target, expr in self.derived.items():
            if isinstance(expr, str):
                expressions.check(expr, names)
            elif not callable(expr):
                raise StudyError(f"derived value {target!r}: expected an expression string or a function, "
                                 f"got {expr!r}")
        self._spec = None
        self._spec_done = False
        self._diagram = None
        self.design = Design(self.parameters, self.method, self.n, self.seed, self.second_order,
                             self.morris_levels)
        if self.chunk_size is not None and int(self.chunk_size) < 1:
            raise StudyError(f"chunk_size must be >= 1, got {self.chunk_size}")

    # ------------------------------------------------------------------ the system
    @property
    def spec(self):
        """The registry entry when ``system`` is a registered name (else None)."""
        if not self._spec_done:
            self._spec_done = True
            s = self.system
            if isinstance(s, str) and ":" not in s and not s.endswith(".py"):
                from ..registry import get_system
                self._spec = get_system(s)
        return self._spec

    def build(self):
        """The diagram to simulate (built once per process)."""
        if self._diagram is None:
            from ..block import Block
            from ..diagram import DiagramBuilder
            from ..simulator import as_diagram
            s = self.system
            if self.spec is not None:
                obj = self.spec.factory(**self.options)
            else:
                obj = resolve_callable(s) if isinstance(s, str) else s
                if isinstance(obj, DiagramBuilder):
                    obj = obj.build()
                if not isinstance(obj, Block):
                    if not callable(obj):
                        raise StudyError(f"study system {_system_name(s)}: not a Block, Diagram or factory")
                    obj = obj(**self.options)
                elif self.options:
                    raise StudyError(f"study system {_system_name(s)} is an object: options "
                                     f"{sorted(self.options)} cannot be applied (give a factory)")
                if isinstance(obj, DiagramBuilder):
                    obj = obj.build()
                if not isinstance(obj, Block):
                    raise StudyError(f"study system {_system_name(s)} gave a {type(obj).__name__}, not a Block")
            self._diagram = as_diagram(obj)
        return self._diagram

    def __getstate__(self):
        st = dict(self.__dict__)
        st["_diagram"] = None          # rebuilt in the worker: structure, not state, travels
        if not isinstance(self.system, str):
            st["_diagram"] = self._diagram
        st["_spec"], st["_spec_done"] = None, False
        return st

    # ------------------------------------------------------------------ run settings
    @property
    def run_duration(self) -> float:
        d = self.duration if self.duration is not None else (self.spec.duration if self.spec else None)
        if d is None:
            raise StudyError(f"study of {_system_name(self.system)}: give duration (no registry default)")
        return float(d)

    @property
    def run_step(self) -> float:
        h = self.step if self.step is not None else (self.spec.step if self.spec else None)
        if h is None:
            raise StudyError(f"study of {_system_name(self.system)}: give step (no registry default)")
        return float(h)

    @property
    def run_master(self) -> str:
        return self.master or (self.spec.master if self.spec else "gauss-seidel")

    @property
    def n_variants(self) -> int:
        return self.design.n_variants

    @property
    def chunk(self) -> int:
        return int(self.chunk_size or DEFAULT_CHUNK)

    def record_signals(self):
        """Signals the metrics need (None: every output, when a function metric names none)."""
        if self.record is not None:
            return list(self.record)
        sig = []
        for m in self.metrics.values():
            if m.signals is None:
                return None
            sig += [s for s in m.signals if s not in sig]
        return sig

    # ------------------------------------------------------------------ values of a chunk
    def _var_shape(self, diagram, target):
        from ..diagram import Diagram
        parts = target.split(".")
        block = diagram.blocks.get(parts[0])
        rest = parts[1:]
        while isinstance(block, Diagram) and len(rest) > 1 and rest[0] in block.blocks:
            block, rest = block.blocks[rest[0]], rest[1:]
        var = getattr(block, "variables", {}).get(".".join(rest)) if block is not None else None
        return None if var is None else tuple(var.shape)

    def _per_instance(self, diagram, target, value, m, single=False):
        """``value`` as an array of full shape (m,) + variable shape. ``single``: one value for all
        variants (a scalar, an array of the variable's shape, or that with a leading axis of 1)."""
        shape = self._var_shape(diagram, target)
        v = np.asarray(value, float)
        if shape is None:                       # unknown target: validate() reports it
            return v
        if single:
            if v.shape == (1,) + shape and v.shape != shape:
                v = v[0]
            want = shape
        else:
            if v.shape == (m,) and shape:       # one value per variant for every element
                v = v.reshape((m,) + (1,) * len(shape))
            want = (m,) + shape
        try:
            out = np.broadcast_to(v, want)
        except ValueError:
            raise StudyError(f"value for {target!r} has shape {np.shape(value)}; the variable has shape "
                             f"{shape} ({'one value' if single else f'{m} variants'})") from None
        return np.broadcast_to(out, (m,) + shape).copy()

    def namespace(self, rows: dict, seeds, start: int) -> dict:
        """Parameter arrays by name ((m,) or (m, *shape)), plus ``seed`` and ``variant``."""
        m = len(seeds)
        ns = {}
        for name, p in self.parameters.items():
            if p.shape:
                from .params import columns
                ns[name] = np.stack([rows[c] for c in columns(name, p)], axis=-1).reshape((m,) + p.shape)
            else:
                ns[name] = rows[name]
        ns["seed"] = np.asarray(seeds)
        ns["variant"] = np.arange(start, start + m, dtype=np.int64)
        return ns

    def values_for(self, rows: dict, seeds, start: int, diagram=None) -> dict:
        """Engine values (``block.variable`` -> array (m,) + shape) for variants ``start ..``."""
        d = diagram if diagram is not None else self.build()
        m = len(seeds)
        vals = {}
        if self.use_system_values and self.spec is not None and self.spec.values is not None:
            for k, v in dict(self.spec.values(1)).items():
                vals[k] = self._per_instance(d, k, v, m, single=True)
        for k, v in self.values.items():
            vals[k] = self._per_instance(d, k, v, m, single=True)
        ns = self.namespace(rows, seeds, start)
        for name, p in self.parameters.items():
            if p.target != "":                  # target "": used only in derived expressions
                vals[p.target or name] = self._per_instance(d, p.target or name, ns[name], m)
        for target, expr in self.derived.items():
            v = expressions.evaluate(expr, ns) if isinstance(expr, str) else resolve_callable(expr)(ns)
            full = (m,) + np.shape(v)[1:] if np.ndim(v) else (m,)
            vals[target] = self._per_instance(d, target, np.broadcast_to(np.asarray(v, float), full), m)
        if self.seed_target:
            vals[self.seed_target] = self._per_instance(d, self.seed_target, np.asarray(seeds, float), m)
        return vals

    def rows(self, start: int, stop: int):
        """(parameter columns, seeds) of variants ``start .. stop-1``."""
        return self.design.rows(start, stop), variant_seeds(self.seed, start, stop)

    # ------------------------------------------------------------------ checks
    def validate(self):
        """Build the system and set up (not run) one variant: unknown targets, bad values or
        unrecordable signals fail here, at once, rather than in every chunk."""
        from ..simulator import Simulator
        rows, seeds = self.rows(0, min(1, self.n_variants))
        d = self.build()
        vals = self.values_for(rows, seeds, 0, d)
        for target in vals:
            if self._var_shape(d, target) is None:
                raise StudyError(f"study of {_system_name(self.system)}: no variable {target!r} "
                                 f"(blocks: {', '.join(sorted(d.blocks))})")
        for m in self.metrics.values():
            if isinstance(m, Function):
                resolve_callable(m.fn)
        sim = Simulator(d, master=self.run_master, step=self.run_step, n=1, values=vals,
                        record=self.record_signals(), progress=False)
        sim.close()
        _ = self.run_duration
        return self

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        """A JSON-able description (what TOML files hold; callables as ``module:attr``)."""
        def plain(v):
            if isinstance(v, np.ndarray):
                return v.tolist()
            if isinstance(v, (np.floating, np.integer)):
                return v.item()
            if isinstance(v, (list, tuple)):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {str(k): plain(x) for k, x in v.items()}
            if callable(v):
                return callable_name(v)
            return v
        d = {"name": self.name, "system": _system_name(self.system), "method": self.method, "n": self.n,
             "seed": self.seed, "duration": self.run_duration, "step": self.run_step, "master": self.run_master,
             "interval": self.interval, "seed_target": self.seed_target,
             "use_system_values": self.use_system_values, "check_finite": self.check_finite,
             "parameters": {k: p.to_dict() for k, p in self.parameters.items()},
             "metrics": {k: m.to_dict() for k, m in self.metrics.items()},
             "values": plain(self.values), "derived": plain(self.derived), "options": plain(self.options),
             "record": self.record}
        if self.method == "saltelli":
            d["second_order"] = self.second_order
        if self.method == "morris":
            d["morris_levels"] = self.morris_levels
        return {k: v for k, v in d.items() if v is not None and v != {}}

    def fingerprint(self) -> str:
        """Hash of everything that determines the results (not how they are chunked or run)."""
        d = self.to_dict()
        d.pop("name", None)
        if not isinstance(self.system, str):
            import pickle
            try:
                d["system_pickle"] = hashlib.sha256(pickle.dumps(self.build())).hexdigest()
            except Exception:  # noqa: BLE001 - an unpicklable object is hashed by its description
                d["system_text"] = self.build().to_text()
        for k, m in self.metrics.items():
            if isinstance(m, Function) and not isinstance(m.fn, str) and "<" in callable_name(m.fn):
                try:
                    import cloudpickle
                    d["metrics"][k]["code"] = hashlib.sha256(cloudpickle.dumps(m.fn)).hexdigest()
                except Exception:  # noqa: BLE001 - not picklable by value: named by module:qualname only
                    d["metrics"][k]["code"] = None
        text = json.dumps(d, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, d: dict, base: Path | None = None) -> Study:
        d = dict(d)
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise StudyError(f"unknown study field(s) {sorted(unknown)}; known: {sorted(known)}")
        if "system" not in d:
            raise StudyError("a study needs `system` (a registered name, module:attr or file.py:attr)")
        if base is not None and isinstance(d["system"], str) and ".py" in d["system"]:
            path, _, attr = d["system"].partition(":")
            if not Path(path).is_absolute():
                d["system"] = f"{(base / path).as_posix()}:{attr}" if attr else (base / path).as_posix()
        if base is not None:                 # file.py:function metrics, relative to the study file
            metrics = {}
            for k, m in dict(d.get("metrics", {})).items():
                if isinstance(m, dict) and isinstance(m.get("function"), str) and ".py:" in m["function"]:
                    path, _, attr = m["function"].rpartition(":")
                    if not Path(path).is_absolute():
                        m = {**m, "function": f"{(base / path).as_posix()}:{attr}"}
                metrics[k] = m
            d["metrics"] = metrics
        return cls(**d)

    @classmethod
    def from_toml(cls, path) -> Study:
        """Read a study file (TOML; relative ``file.py`` references are relative to it)."""
        import tomllib
        p = Path(path)
        try:
            with open(p, "rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise StudyError(f"{p}: not valid TOML: {e}") from None
        data.setdefault("name", p.stem)
        return cls.from_dict(data, base=p.parent)

    # ------------------------------------------------------------------ running
    def run(self, out, **kw):
        """Run (or resume) the study into the dataset directory ``out``; see :func:`cosim.study.run_study`."""
        from .executor import run_study
        return run_study(self, out, **kw)

    def chunks(self, chunk_size: int | None = None):
        """Chunk boundaries [(start, stop)] of the batch axis."""
        c = int(chunk_size or self.chunk)
        n = self.n_variants
        return [(a, min(a + c, n)) for a in range(0, n, c)] if n else []

    def __repr__(self):
        return (f"Study({self.name or _system_name(self.system)!r}, method={self.method!r}, "
                f"{self.n_variants} variants, parameters={list(self.parameters)}, metrics={list(self.metrics)})")


def n_chunks(n: int, chunk: int) -> int:
    return math.ceil(n / chunk)
