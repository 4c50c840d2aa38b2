"""Errors raised by microcosim. Every message names the block, the port and the offending value."""

from __future__ import annotations


class MicrocosimError(Exception):
    """Base class of all microcosim errors."""


class ParameterError(MicrocosimError, ValueError):
    """A parameter or start value that is unknown, of the wrong shape, out of range or not finite."""


class DeclarationError(MicrocosimError, TypeError):
    """A variable or block declaration that cannot be right (raised when the block class is created
    or a variable is declared), naming the block class and the variable."""


class DiagramError(MicrocosimError, ValueError):
    """A diagram that cannot be built: unknown or duplicate names, unconnected inputs, unit or shape
    mismatches, algebraic loops."""


class UnitMismatchError(DiagramError):
    pass


class ShapeMismatchError(DiagramError):
    pass


class UnconnectedInputError(DiagramError):
    pass


class AlgebraicLoopError(DiagramError):
    """A cycle of direct feed-through; ``cycle`` lists the ports ``block.port`` around it."""

    def __init__(self, msg, cycle=()):
        super().__init__(msg)
        self.cycle = list(cycle)


class ContextError(MicrocosimError, AttributeError):
    """A block read or wrote a name on its context that it did not declare (a typo, or a working
    value that must be declared as ``State``/``Local``/``Work``)."""


class SimulationError(MicrocosimError, RuntimeError):
    """A run that stopped early. ``result`` holds everything recorded up to the failure;
    ``block``, ``port``, ``time`` say where it happened."""

    def __init__(self, msg, *, block=None, port=None, time=None, result=None):
        super().__init__(msg)
        self.block, self.port, self.time, self.result = block, port, time, result


class NonFiniteError(SimulationError):
    """NaN or Inf appeared in a signal."""


class LoopConvergenceError(SimulationError):
    """The algebraic-loop solver did not converge."""


class StepRejectedError(SimulationError):
    """A step could not be completed (error control gave up, or rollback is impossible)."""


class BlockError(SimulationError):
    """A block's callback (``init``, ``output``, ``step``, ...) raised: the message names the block's
    path, the method and the simulated time; ``original`` is the exception the block raised."""

    def __init__(self, msg, *, block=None, method=None, time=None, original=None, result=None):
        super().__init__(msg, block=block, time=time, result=result)
        self.method, self.original = method, original


class ResourceError(MicrocosimError, ValueError):
    """A run whose settings need more memory (or steps) than is sensible; the message gives the
    estimate and the limit."""


class ResultFileError(MicrocosimError, ValueError):
    """A result file that cannot be read (not a result file, truncated before its header, corrupt)."""


class ResultWriteError(SimulationError):
    """Results could not be written (disk full, file system error); ``result`` holds every row
    computed, in memory."""


class EarlyReturn(Exception):
    """Control flow between engine and masters (not an error a user sees): a block's ``step``
    stopped before the step's end, at ``t_reached``."""

    def __init__(self, block: str, t_reached: float):
        super().__init__(block, t_reached)
        self.block, self.t_reached = block, t_reached


class ContractError(SimulationError):
    """Check mode (``simulate(..., check=True)``): a block broke the block contract — an output not
    written by ``output()``, an input or output array mutated in place instead of rebound."""
