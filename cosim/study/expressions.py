"""Derived values of a study: small arithmetic expressions of the varied parameters.

``"body.mu_d" = "0.9 * mu_s"`` (TOML ``[derived]``) sets a variable from the parameters of each
variant. Allowed: numbers, parameter names (``seed`` and ``variant`` too), ``+ - * / // % **``,
comparisons, subscripts (``mu[..., 0]``) and the numpy functions listed in :data:`FUNCTIONS`.
Nothing else is evaluated (no attributes, no builtins), so a study file cannot run code.
"""

from __future__ import annotations

import ast

import numpy as np

from ..errors import ParameterError

FUNCTIONS = {name: getattr(np, name) for name in (
    "sqrt", "exp", "log", "log10", "log2", "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2",
    "sinh", "cosh", "tanh", "abs", "minimum", "maximum", "where", "clip", "floor", "ceil", "round",
    "hypot", "sign", "stack", "full_like", "ones_like", "zeros_like")}
FUNCTIONS["pi"] = np.pi
_ALLOWED = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.Name, ast.Load, ast.Call,
            ast.Subscript, ast.Slice, ast.Tuple, ast.Compare, ast.IfExp, ast.operator, ast.unaryop,
            ast.cmpop, ast.keyword, ast.List)


def check(expr: str, names) -> ast.Expression:
    """Parse and vet ``expr``; ``names`` are the parameter names it may use."""
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError as e:
        raise ParameterError(f"derived expression {expr!r}: {e.msg}") from None
    known = set(names) | set(FUNCTIONS)
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED):
            raise ParameterError(f"derived expression {expr!r}: {type(node).__name__} is not allowed")
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float, type(Ellipsis))):
            raise ParameterError(f"derived expression {expr!r}: only numeric constants are allowed")
        if isinstance(node, ast.Name) and node.id not in known:
            raise ParameterError(f"derived expression {expr!r}: unknown name {node.id!r} "
                                 f"(parameters: {', '.join(sorted(names))})")
        if isinstance(node, ast.Call) and not (isinstance(node.func, ast.Name) and node.func.id in FUNCTIONS):
            raise ParameterError(f"derived expression {expr!r}: only the functions "
                                 f"{', '.join(sorted(FUNCTIONS))} may be called")
    return tree


def evaluate(expr: str, namespace: dict):
    tree = check(expr, namespace)
    return eval(compile(tree, "<derived>", "eval"), {"__builtins__": {}}, {**FUNCTIONS, **namespace})
