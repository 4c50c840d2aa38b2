"""Check mode: verify the block contract at run time (``simulate(..., check=True)`` or the
environment variable ``MICROCOSIM_CHECK=1``).

Every call of a block's ``init``, ``output`` and ``step`` is wrapped:

* ``output`` must write (rebind) **every** declared output: before the call each output is replaced
  by a fresh copy of its value, and an output still holding that copy afterwards was either not
  written or mutated in place — both are errors;
* no call may mutate an **input** array in place (inputs are references to upstream outputs: an
  in-place change corrupts the source block and every other reader);
* ``step`` and ``init`` may not mutate an **output** array in place either (downstream blocks hold
  it by reference); they may rebind outputs.

A violation raises :class:`~cosim.errors.ContractError` naming block, variable and time. Check mode
copies every port at every call: it is for testing a new block, not for production runs.
"""

from __future__ import annotations

import numpy as np

from .errors import ContractError


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


class _Checked:
    """A block seen through the contract checks (everything else delegates to the block)."""

    def __init__(self, name: str, block):
        self.__dict__["_name"] = name
        self.__dict__["_inner"] = block

    def __getattr__(self, attr):
        return getattr(self.__dict__["_inner"], attr)

    def _guard_inputs(self, s, what, t, call):
        d = s.__dict__
        block = self._inner
        ins = {k: (d[k], np.array(d[k], copy=True)) for k in block.inputs}
        outs = {k: (d[k], np.array(d[k], copy=True)) for k in block.outputs}
        result = call()
        for k, (ref, before) in ins.items():
            if not _same(ref, before):
                raise ContractError(
                    f"block {self._name!r} ({block.type_name}) mutated its input {k!r} in place in "
                    f"{what}() at t={t!r} s; inputs are read-only (they are the upstream block's output "
                    f"arrays)", block=self._name, port=k, time=t)
        for k, (ref, before) in outs.items():
            if what != "output" and not _same(ref, before):
                raise ContractError(
                    f"block {self._name!r} ({block.type_name}) mutated its output {k!r} in place in "
                    f"{what}() at t={t!r} s; rebind it (s.{k} = new_array) instead of writing into it",
                    block=self._name, port=k, time=t)
        return result

    def init(self, s, t0):
        return self._guard_inputs(s, "init", t0, lambda: self._inner.init(s, t0))

    def step(self, s, t, h):
        return self._guard_inputs(s, "step", t, lambda: self._inner.step(s, t, h))

    def output(self, s, t):
        d = s.__dict__
        block = self._inner
        old = {k: d[k] for k in block.outputs}
        keep = {k: np.array(v, copy=True) for k, v in old.items()}
        markers = {}
        for k, v in old.items():
            markers[k] = np.array(v, copy=True)
            d[k] = markers[k]
        try:
            self._guard_inputs(s, "output", t, lambda: block.output(s, t))
        except ContractError:
            raise
        for k, marker in markers.items():
            if d[k] is marker:
                changed = not _same(marker, keep[k])
                raise ContractError(
                    f"block {self._name!r} ({block.type_name}): output() did not "
                    f"{'rebind' if changed else 'write'} output {k!r} at t={t!r} s"
                    + (" (it was mutated in place; write s.{0} = new_array)".format(k) if changed else
                       f" (every output must be assigned in output(): s.{k} = ...)"),
                    block=self._name, port=k, time=t)
            if not _same(old[k], keep[k]):
                raise ContractError(
                    f"block {self._name!r} ({block.type_name}) mutated the previous array of output "
                    f"{k!r} in place in output() at t={t!r} s", block=self._name, port=k, time=t)
            arr = np.asarray(d[k])
            want = (s.n,) + block.outputs[k].shape
            if arr.shape != want:
                raise ContractError(
                    f"block {self._name!r} ({block.type_name}): output {k!r} has shape {arr.shape} at "
                    f"t={t!r} s, expected {want}", block=self._name, port=k, time=t)


def install_contract_checks(engine) -> None:
    """Wrap every block of ``engine`` (and of nested diagrams' engines) with the contract checks.
    The diagram (structure) is not changed: only this engine sees the wrappers."""
    from .diagram import Diagram
    engine._blocks = {name: _Checked(name, b) for name, b in engine._blocks.items()}
    for name, ctx in engine.contexts.items():
        inner = getattr(ctx, "_engine", None)
        if isinstance(engine._blocks[name]._inner, Diagram) and inner is not None:
            install_contract_checks(inner)
