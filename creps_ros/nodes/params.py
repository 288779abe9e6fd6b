"""Parameter declarations from one table per node.

Each node lists its parameters once as :class:`ParamSpec` (name, default,
description, range, read-only). :func:`declare` turns the table into ROS
parameters with descriptors; the YAML files under ``config/`` override the
defaults, and a test checks that every YAML key is declared and every value is
in range, so the two cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    read_only: bool = False
    #: the only values a string parameter may take (None: any)
    choices: tuple[str, ...] | None = None

    def check(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable, or None."""
        if self.choices is not None and value not in self.choices:
            return f"{self.name} must be one of {list(self.choices)}, got {value!r}"
        if isinstance(self.default, bool) != isinstance(value, bool):
            return f"{self.name} must be a bool" if isinstance(self.default, bool) else (
                f"{self.name} must not be a bool")
        if isinstance(self.default, int | float) and not isinstance(self.default, bool):
            if not isinstance(value, int | float):
                return f"{self.name} must be a number, got {value!r}"
            if self.min is not None and value < self.min:
                return f"{self.name}={value} is below its minimum {self.min}"
            if self.max is not None and value > self.max:
                return f"{self.name}={value} is above its maximum {self.max}"
        if isinstance(self.default, list | tuple):
            if not isinstance(value, list | tuple) or len(value) != len(self.default):
                return f"{self.name} must be a list of {len(self.default)} values"
        return None

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices is not None:
            d.additional_constraints = f"one of {', '.join(self.choices)}"
        if isinstance(self.default, float) and (self.min is not None or self.max is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.min if self.min is not None else -1e300),
                to_value=float(self.max if self.max is not None else 1e300), step=0.0)]
        elif isinstance(self.default, int) and not isinstance(self.default, bool) and (
                self.min is not None or self.max is not None):
            d.integer_range = [IntegerRange(
                from_value=int(self.min if self.min is not None else -(2**62)),
                to_value=int(self.max if self.max is not None else 2**62), step=1)]
        return d


def declare(node, specs: list[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node``; returns the current values by name, kept up to
    date with every accepted parameter change.

    Values outside their range (from a YAML file or the command line) make the
    declaration fail with a message naming the parameter, so a broken config
    stops the node at start-up instead of running with a surprise.
    """
    values = {}
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        param = node.declare_parameter(spec.name, default, spec.descriptor())
        value = param.value
        problem = spec.check(value)
        if problem:
            raise ValueError(f"parameter {problem}")
        values[spec.name] = value
    by_name = {s.name: s for s in specs}

    def on_set(params) -> SetParametersResult:
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            problem = spec.check(p.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def after_set(params) -> None:
        # the returned dict follows every accepted change, so a node that reads
        # ``self.p[name]`` where it uses a parameter applies it at once; a parameter read
        # only at start-up must be declared read_only
        for p in params:
            if p.name in values:
                values[p.name] = p.value

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(after_set)
    return values
