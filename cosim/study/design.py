"""Designs: which parameter values each variant of a study gets, and each variant's seed.

Everything here is a function of the study definition and of the variant index only — never of
how the variants are split into chunks — so a study computed in chunks of 10 or of 10,000, locally
or on a cluster, gives the same values to the same variant.

Methods (``Study(method=...)``):

* ``grid`` — full factorial over the levels of every parameter (parameters sharing a ``group``
  advance together); row-major order, the first parameter slowest. Variant ``i`` is
  ``numpy.unravel_index(i, shape)``, computed per chunk.
* ``random`` — plain Monte Carlo: variant ``i`` draws its unit coordinates from its own generator,
  seeded by ``SeedSequence(seed, spawn_key=(i,))`` (so variant ``i`` is the same for any ``n``).
* ``lhs`` / ``sobol`` — Latin hypercube / scrambled Sobol' sequence of ``n`` points from
  ``scipy.stats.qmc`` (seeded with ``seed``).
* ``saltelli`` — the Saltelli/Sobol' design of SALib for Sobol indices: ``n·(2d + 2)`` variants
  (``n·(d + 2)`` without second-order indices), ``n`` a power of two.
* ``morris`` — ``n`` Morris trajectories of SALib on ``levels`` levels: ``n·(d + 1)`` variants.

Sampled methods work in the unit cube; each column goes through its parameter's inverse CDF.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .params import columns

METHODS = ("grid", "random", "lhs", "sobol", "saltelli", "morris")


def variant_seeds(seed: int, start: int, stop: int) -> np.ndarray:
    """Per-variant seeds (int64 >= 0) derived from the study seed and the variant index."""
    out = np.empty(stop - start, np.int64)
    for j, i in enumerate(range(start, stop)):
        out[j] = int(np.random.SeedSequence(int(seed), spawn_key=(i,)).generate_state(1, np.uint64)[0] >> np.uint64(1))
    return out


class Design:
    """The table of parameter columns of a study: ``rows(start, stop)`` -> {column: (m,) array}."""

    def __init__(self, parameters: dict, method: str = "grid", n: int | None = None, seed: int = 0,
                 second_order: bool = True, levels: int = 4):
        if method not in METHODS:
            raise ParameterError(f"unknown study method {method!r}; choose one of {', '.join(METHODS)}")
        self.parameters = dict(parameters)
        self.method = method
        self.seed = int(seed)
        self.second_order = bool(second_order)
        self.morris_levels = int(levels)
        # scalar columns: (column name, parameter name, parameter)
        self.cols = [(c, name, p) for name, p in self.parameters.items() for c in columns(name, p)]
        self.names = [c for c, _, _ in self.cols]
        self.d = len(self.cols)
        self._unit = None
        if method == "grid":
            self._axes = self._grid_axes()
            self.shape = tuple(len(ax[1]) for ax in self._axes)
            self.n_variants = int(np.prod(self.shape, dtype=np.int64)) if self.shape else 1
        else:
            if n is None or int(n) < 1:
                raise ParameterError(f"method {method!r} needs n >= 1 (number of samples)")
            if self.d == 0:
                raise ParameterError(f"method {method!r} needs at least one varied parameter")
            self.n = int(n)
            if method == "random":
                self.n_variants = self.n
            elif method == "saltelli":
                self.n_variants = self.n * (2 * self.d + 2 if self.second_order else self.d + 2)
            elif method == "morris":
                self.n_variants = self.n * (self.d + 1)
            else:
                self.n_variants = self.n

    def __getstate__(self):
        st = dict(self.__dict__)
        st["_unit"] = None              # workers get their rows with the task, not the whole design
        return st

    # ---------------------------------------------------------------- grid
    def _grid_axes(self):
        """[(axis label, list of (column, level array))]: one axis per ungrouped column, one per group."""
        axes, groups = [], {}
        for c, name, p in self.cols:
            lv = p.levels()
            if p.group is None:
                axes.append((c, [(c, lv)]))
            else:
                if p.group not in groups:
                    groups[p.group] = (p.group, [])
                    axes.append(groups[p.group])
                groups[p.group][1].append((c, lv))
        out = []
        for label, members in axes:
            k = {len(lv) for _, lv in members}
            if len(k) != 1:
                raise ParameterError(f"grid group {label!r}: its parameters have different numbers of "
                                     f"levels ({', '.join(f'{c}: {len(lv)}' for c, lv in members)})")
            out.append((label, [lv for _, lv in members], [c for c, _ in members]))
        return [(label, lvs[0], lvs, cs) for label, lvs, cs in out]

    # ---------------------------------------------------------------- sampled
    def unit(self) -> np.ndarray:
        """The whole design in the unit cube, (n_variants, d) (sampled methods but ``random``)."""
        if self._unit is None:
            problem = {"num_vars": self.d, "names": self.names, "bounds": [[0.0, 1.0]] * self.d}
            if self.method == "lhs":
                from scipy.stats import qmc
                u = qmc.LatinHypercube(d=self.d, rng=np.random.default_rng(self.seed)).random(self.n)
            elif self.method == "sobol":
                from scipy.stats import qmc
                u = qmc.Sobol(d=self.d, scramble=True, rng=np.random.default_rng(self.seed)).random(self.n)
            elif self.method == "saltelli":
                from SALib.sample import sobol as salib_sobol
                u = salib_sobol.sample(problem, self.n, calc_second_order=self.second_order, scramble=True,
                                       seed=self.seed)
            elif self.method == "morris":
                from SALib.sample import morris as salib_morris
                u = salib_morris.sample(problem, self.n, num_levels=self.morris_levels, seed=self.seed)
            else:
                raise AssertionError(self.method)
            self._unit = np.asarray(u, float)
        return self._unit

    def unit_rows(self, start, stop) -> np.ndarray:
        if self.method == "random":
            u = np.empty((stop - start, self.d))
            for j, s in enumerate(variant_seeds(self.seed ^ 0x5EED, start, stop)):
                u[j] = np.random.default_rng(int(s)).random(self.d)
            return u
        return self.unit()[start:stop]

    # ---------------------------------------------------------------- rows
    def rows(self, start: int, stop: int) -> dict:
        """Column values of variants ``start .. stop-1`` as {column: (m,) float array}."""
        if not (0 <= start <= stop <= self.n_variants):
            raise ParameterError(f"variant range {start}..{stop} outside 0..{self.n_variants}")
        idx = np.arange(start, stop, dtype=np.int64)
        out = {}
        if self.method == "grid":
            if not self._axes:
                return out
            sub = np.unravel_index(idx, self.shape)
            for (label, _, lvs, cs), k in zip(self._axes, sub):
                for c, lv in zip(cs, lvs):
                    out[c] = np.asarray(lv, float)[k]
            return {c: out[c] for c in self.names}
        u = self.unit_rows(start, stop)
        for j, (c, _, p) in enumerate(self.cols):
            out[c] = np.asarray(p.ppf(u[:, j]), float)
        return out

    def problem(self) -> dict:
        """The SALib problem of the design (in the unit cube: the indices do not depend on it)."""
        return {"num_vars": self.d, "names": list(self.names), "bounds": [[0.0, 1.0]] * self.d}
