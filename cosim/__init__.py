"""microcosim co-simulation engine.

Structure (:class:`Block`, :class:`DiagramBuilder` → :class:`Diagram`) is separate from run-time
state (:class:`Context`, :class:`Engine`) and from the algorithms that advance it
(:mod:`cosim.masters`). :func:`simulate` runs anything in one call.
"""

from ._version import __version__
from .block import Block, Context, require
from .diagram import Connection, Diagram, DiagramBuilder, PortRef
from .engine import Engine
from .errors import (AlgebraicLoopError, ContextError, ContractError, DeclarationError, DiagramError,
                     LoopConvergenceError, MicrocosimError,
                     NonFiniteError, ParameterError, ShapeMismatchError, SimulationError,
                     StepRejectedError, UnconnectedInputError, UnitMismatchError)
from .masters import GaussSeidel, Jacobi, Master, MultiRate, VariableStep, make_master
from .recording import Result
from .simulator import Simulator, as_diagram, simulate
from .timebase import TICK
from .variables import Input, Local, Output, Parameter, State, Variable, Work, per_instance

__all__ = [
    "__version__",
    "Block", "Context", "require", "Connection", "Diagram", "DiagramBuilder", "PortRef", "Engine",
    "AlgebraicLoopError", "ContextError", "ContractError", "DeclarationError", "DiagramError",
    "LoopConvergenceError", "MicrocosimError", "NonFiniteError",
    "ParameterError", "ShapeMismatchError", "SimulationError", "StepRejectedError",
    "UnconnectedInputError", "UnitMismatchError", "GaussSeidel", "Jacobi", "Master", "MultiRate",
    "VariableStep", "make_master", "Result", "Simulator", "as_diagram", "simulate", "TICK",
    "Input", "Local", "Output", "Parameter", "State", "Variable", "Work", "per_instance",
]
