"""Parameter declarations from one table per node.

Each node lists its parameters once as :class:`ParamSpec` (name, default,
description, range, read-only). :func:`declare` turns the table into ROS
parameters with descriptors; the YAML files under ``config/`` override the
defaults, and a test checks that every YAML key is declared and every value is
in range, so the two cannot drift apart.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

#: parameters rclpy declares itself (never in a node's table)
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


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

    def range_text(self) -> str:
        """The accepted values, for a message: ``range [lo, hi]``, ``one of [...]`` or
        the kind of value."""
        if self.choices is not None:
            return f"one of {list(self.choices)}"
        if self.min is not None or self.max is not None:
            return f"range [{self.min}, {self.max}]"
        if isinstance(self.default, list | tuple):
            return f"a list of {len(self.default)} values"
        return f"a {type(self.default).__name__}"

    def widened(self, value: Any) -> Any:
        """``value`` as this parameter's type where YAML or the command line wrote an
        integer for a floating-point value (``2`` for 2.0, ``[0, 1]`` for [0.0, 1.0]);
        otherwise unchanged."""
        if isinstance(self.default, float) and isinstance(value, int) \
                and not isinstance(value, bool):
            return float(value)
        if isinstance(self.default, list | tuple) and self.default \
                and all(isinstance(x, float) for x in self.default) \
                and isinstance(value, list | tuple) \
                and all(isinstance(x, int) and not isinstance(x, bool) for x in value):
            return [float(x) for x in value]
        return value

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
    by_name = {s.name: s for s in specs}
    # rclpy keeps a node's overrides (command line and parameter files) here before any
    # declaration: the only place to see a misspelt name, or an integer for a double
    overrides = getattr(node, "_parameter_overrides", {})
    for name in sorted(overrides):
        if name in by_name or name in RCLPY_PARAMETERS or name.startswith("qos_overrides."):
            continue
        near = difflib.get_close_matches(name, list(by_name), n=1, cutoff=0.8)
        if near:
            raise ValueError(f"unknown parameter {name!r} (did you mean {near[0]!r}?); "
                             f"{node.get_name()}'s parameters are in docs/parameters.md")
        node.get_logger().warning(
            f"parameter {name!r} is not one of {node.get_name()}'s and is ignored "
            f"(docs/parameters.md lists them)")
    for spec in specs:
        if spec.name in overrides:
            raw = overrides[spec.name].value
            wide = spec.widened(raw)
            if wide is not raw:
                overrides[spec.name] = Parameter(spec.name, value=wide)
    values = {}
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        given = overrides[spec.name].value if spec.name in overrides else default
        try:
            param = node.declare_parameter(spec.name, default, spec.descriptor())
        except (InvalidParameterValueException, InvalidParameterTypeException):
            raise ValueError(f"parameter {spec.name}={given!r} refused: "
                             f"{spec.check(given) or 'of the wrong type'} "
                             f"(accepted: {spec.range_text()})") from None
        value = param.value
        problem = spec.check(value)
        if problem:
            raise ValueError(f"parameter {problem} (accepted: {spec.range_text()})")
        values[spec.name] = value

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
