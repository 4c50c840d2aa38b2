"""Built-in systems: the dissertation's robots as diagrams of plants blocks, registered for the CLI."""

from . import catalog  # noqa: F401  (registers the systems)
