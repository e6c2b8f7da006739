"""Parameter tables: every node declares its parameters from one table, validated at start and at set time.

A table row names the parameter, its default (which fixes its type), its description (what
`ros2 param describe` shows), whether it is read-only after start, and a check. The same checks run
when the node starts (a bad value is a ParameterError: exit code 2) and on every SetParameters
request (a bad value is refused with the reason; the node keeps its old value), so a value that
would fail at the next goal is refused when it is set.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

# A check gets the value and returns a problem ("must be > 0") or None.
Check = Callable[[Any], "str | None"]
# A cross-parameter check gets every value (name -> value) and returns problems naming parameters.
TableCheck = Callable[[dict[str, Any]], list[str]]


class ParameterError(ValueError):
    """A node's parameters are invalid at start; the message names each parameter and the problem."""


@dataclass(frozen=True)
class Param:
    """One row of a parameter table."""

    name: str
    default: Any  # its type is the parameter's; a Parameter.Type (e.g. STRING_ARRAY): no default, unset
    description: str
    check: Check | None = None
    read_only: bool = False


def parameter_type(value: Any) -> int:
    """The rcl parameter type of a default value (or of a Parameter.Type for a parameter without one)."""
    if isinstance(value, Parameter.Type):
        return int(value.value)
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return ParameterType.PARAMETER_STRING_ARRAY
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, float) for v in value):
        return ParameterType.PARAMETER_DOUBLE_ARRAY
    raise TypeError(f"no parameter type for default {value!r}")


# -- checks -------------------------------------------------------------------------------------
def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def positive(value: Any) -> str | None:
    """A finite number > 0."""
    return None if _number(value) and math.isfinite(value) and value > 0 else "expected a finite number > 0"


def non_negative(value: Any) -> str | None:
    """A finite number >= 0."""
    return None if _number(value) and math.isfinite(value) and value >= 0 else "expected a finite number >= 0"


def finite(value: Any) -> str | None:
    """A finite number."""
    return None if _number(value) and math.isfinite(value) else "expected a finite number"


def at_least(low: float) -> Check:
    """A finite number >= low."""
    def check(value: Any) -> str | None:
        return None if _number(value) and math.isfinite(value) and value >= low else f"expected a number >= {low}"
    return check


def in_range(low: float, high: float) -> Check:
    """A finite number within [low, high]; the table also declares it as the parameter's range."""
    def check(value: Any) -> str | None:
        ok = _number(value) and math.isfinite(value) and low <= value <= high
        return None if ok else f"expected a number within {low}..{high}"
    check.range = (low, high)  # type: ignore[attr-defined]
    return check


def one_of(choices: Iterable[str]) -> Check:
    """One of a fixed set of strings."""
    options = tuple(choices)

    def check(value: Any) -> str | None:
        return None if value in options else f"expected one of {', '.join(options)}"
    return check


def not_empty(value: Any) -> str | None:
    """A non-empty string."""
    return None if isinstance(value, str) and value.strip() else "expected a non-empty string"


class ParameterTable:
    """Declares a node's parameters from rows and keeps them valid at start and at every set."""

    def __init__(self, node: Node, rows: Sequence[Param], check: TableCheck | None = None) -> None:
        self._node = node
        self._rows = {row.name: row for row in rows}
        self._check_all = check
        for row in rows:
            node.declare_parameter(row.name, row.default, _descriptor(row))
        problems = self.problems(self.values())
        if problems:
            raise ParameterError(f"{node.get_name()} parameters: " + "; ".join(problems))
        node.add_on_set_parameters_callback(self._on_set)

    def __getitem__(self, name: str) -> Any:
        """The current value of one parameter of the table."""
        if name not in self._rows:
            raise KeyError(f"{name!r} is not a parameter of {self._node.get_name()}")
        try:
            return self._node.get_parameter(name).value
        except ParameterUninitializedException:  # declared by type only and never set
            return None

    def values(self) -> dict[str, Any]:
        """Every parameter of the table, name -> current value (None for an unset one)."""
        return {name: self[name] for name in self._rows}

    def problems(self, values: dict[str, Any]) -> list[str]:
        """What is wrong with a set of values, each problem naming its parameter and value."""
        out = []
        for name, value in values.items():
            row = self._rows.get(name)
            if row is not None and row.check is not None:
                problem = row.check(value)
                if problem:
                    out.append(f"parameter {name} {value!r}: {problem}")
        if self._check_all is not None and not out:
            out.extend(self._check_all(values))
        return out

    def _on_set(self, params: list) -> SetParametersResult:
        values = self.values()
        values.update({p.name: p.value for p in params if p.name in self._rows})
        problems = self.problems(values)
        return SetParametersResult(successful=not problems, reason="; ".join(problems))


def _descriptor(row: Param) -> ParameterDescriptor:
    kind = parameter_type(row.default)
    descriptor = ParameterDescriptor(description=row.description, type=kind, read_only=row.read_only)
    bounds = getattr(row.check, "range", None)
    if bounds is not None and kind == ParameterType.PARAMETER_DOUBLE:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                              to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None and kind == ParameterType.PARAMETER_INTEGER:
        descriptor.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    return descriptor
