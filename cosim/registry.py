"""Plug-in registry: built-in systems, block classes and CLI commands, found through entry points.

``cosim`` names no package above it. Packages that provide systems, blocks or commands declare
them in their distribution's metadata (``pyproject.toml``)::

    [project.entry-points."microcosim.systems"]
    plants = "plants.systems.catalog"          # a module that calls register_system(...) on import
    [project.entry-points."microcosim.blocks"]
    plants = "plants"                          # a module whose Block subclasses are listed
    [project.entry-points."microcosim.commands"]
    identify = "cosim.ident.cli:add_parser"    # add_parser(subparsers) adds one sub-command

A third-party package registers the same way. A plug-in that fails to load is reported (a
``PluginError`` naming the entry point and its error for systems and blocks; a logged warning
for a CLI command, so that the rest of the CLI still works) — never skipped silently.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from typing import Callable

from .errors import MicrocosimError

log = logging.getLogger("microcosim")

GROUP_SYSTEMS = "microcosim.systems"
GROUP_BLOCKS = "microcosim.blocks"
GROUP_COMMANDS = "microcosim.commands"


class PluginError(MicrocosimError):
    """An entry-point plug-in could not be loaded."""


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
_LOADED: set[str] = set()


def register_system(spec: SystemSpec) -> SystemSpec:
    """Add a named system (called by provider modules at import)."""
    if not isinstance(spec, SystemSpec):
        raise TypeError(f"register_system expects a SystemSpec, got {type(spec).__name__}")
    _SYSTEMS[spec.name] = spec
    return spec


def plugins(group: str) -> list[EntryPoint]:
    """The entry points of ``group``, in a stable order."""
    return sorted(entry_points(group=group), key=lambda ep: ep.name)


def load_plugin(ep: EntryPoint):
    """Load one entry point; a failure is a :class:`PluginError` naming it and the cause."""
    try:
        return ep.load()
    except Exception as e:  # noqa: BLE001 - re-raised with the plug-in named
        raise PluginError(f"plug-in {ep.name!r} ({ep.group} = {ep.value!r}) failed to load: "
                          f"{type(e).__name__}: {e}") from e


def _load_systems():
    for ep in plugins(GROUP_SYSTEMS):
        if ep.value not in _LOADED:
            load_plugin(ep)
            _LOADED.add(ep.value)


def systems() -> dict[str, SystemSpec]:
    _load_systems()
    return dict(_SYSTEMS)


def get_system(name: str) -> SystemSpec:
    _load_systems()
    if name not in _SYSTEMS:
        import difflib
        close = difflib.get_close_matches(name, list(_SYSTEMS), n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise KeyError(f"no built-in system {name!r}; available: {', '.join(sorted(_SYSTEMS)) or 'none'}.{hint}")
    return _SYSTEMS[name]


def block_classes() -> dict[str, type]:
    """Every public Block subclass defined in the modules registered under ``microcosim.blocks``
    (and their submodules), by qualified name."""
    import importlib

    from .block import Block
    roots = {"cosim.library"}
    importlib.import_module("cosim.library")
    _load_systems()            # systems modules may define blocks of their own (under the roots)
    for ep in plugins(GROUP_BLOCKS):
        mod = load_plugin(ep)
        roots.add(getattr(mod, "__name__", ep.value))
    out = {}
    todo = list(Block.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        mod = cls.__module__
        if any(mod == r or mod.startswith(r + ".") for r in roots) and not cls.__name__.startswith("_"):
            out[f"{mod}.{cls.__name__}"] = cls
    return dict(sorted(out.items()))


def add_commands(subparsers) -> None:
    """Add every sub-command registered under ``microcosim.commands`` to an argparse parser. A
    command whose plug-in fails to load is left out with a warning that names it."""
    for ep in plugins(GROUP_COMMANDS):
        try:
            add = load_plugin(ep)
        except PluginError as e:
            log.warning("%s", e)
            continue
        add(subparsers)
