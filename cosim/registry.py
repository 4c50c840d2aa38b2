"""Named built-in systems (diagram factories with run defaults) and block classes, for the CLI."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

#: modules that register systems/blocks when imported (missing optional ones are skipped)
PROVIDERS = ("systems",)


@dataclass
class SystemSpec:
    name: str
    factory: Callable            # (**options) -> Diagram
    description: str
    duration: float              # s
    step: float                  # s, communication step
    master: str = "gauss-seidel"
    record: list | None = None   # signals to record (None: all outputs)
    interval: float | None = None
    plots: list = field(default_factory=list)   # [(title, [signals])] for the default figure
    postprocess: Callable | None = None         # (result, outdir) -> dict of summary numbers
    n: int = 1                                  # default batch size
    values: Callable | None = None              # (n) -> per-instance values, e.g. random friction


_SYSTEMS: dict[str, SystemSpec] = {}


def register_system(spec: SystemSpec) -> SystemSpec:
    _SYSTEMS[spec.name] = spec
    return spec


def systems() -> dict[str, SystemSpec]:
    _load()
    return dict(_SYSTEMS)


def get_system(name: str) -> SystemSpec:
    _load()
    if name not in _SYSTEMS:
        import difflib
        close = difflib.get_close_matches(name, list(_SYSTEMS), n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise KeyError(f"no built-in system {name!r}; available: {', '.join(sorted(_SYSTEMS)) or 'none'}.{hint}")
    return _SYSTEMS[name]


def block_classes() -> dict[str, type]:
    """Every Block subclass defined in the cosim, plants and fmus packages, by qualified name."""
    from .block import Block
    for mod in ("cosim.library", "plants", "fmus", "hw", "ident"):
        try:
            importlib.import_module(mod)
        except ImportError:
            pass
    out = {}
    todo = list(Block.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        mod = cls.__module__
        if mod.split(".")[0] in ("cosim", "plants", "fmus", "hw", "ident") and not cls.__name__.startswith("_"):
            out[f"{mod}.{cls.__name__}"] = cls
    return dict(sorted(out.items()))


def _load():
    for mod in PROVIDERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
