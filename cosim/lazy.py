"""Lazy re-exports for packages (PEP 562): public names resolve to their submodule on first use, so
that importing a light submodule (a CLI sub-command's parser) does not import scipy or compile
numba kernels. A package keeps a ``TYPE_CHECKING`` import block so IDEs and type checkers see the
names."""

from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, where: dict[str, str]):
    """``(__getattr__, __dir__)`` for package ``package`` whose name ``k`` lives in submodule
    ``where[k]``; a resolved name is cached in the package's namespace."""

    def __getattr__(name):
        mod = where.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        sub = importlib.import_module(f".{mod}", package)
        value = getattr(sub, name)
        pkg = sys.modules[package]
        setattr(pkg, name, value)
        # importing submodule ``mod`` bound the package attribute ``mod`` to the module; a public
        # name spelled like its submodule (cosim.ident.tfest the function, in module tfest) must
        # win, or a later ``from package import mod`` would return the module
        if mod in where and where[mod] == mod:
            setattr(pkg, mod, getattr(sub, mod))
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
