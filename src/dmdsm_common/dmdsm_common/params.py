"""Parameter declaration with descriptors and ranges.

Every node parameter is declared through :func:`declare` so it carries a description, a range
(numbers) or a list of choices (strings), and a read-only flag where changing it at run time
makes no sense. rclpy enforces numeric ranges on ``set_parameters``; choices are enforced by
the callback installed by :func:`enforce_choices`.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)


def declare(node: Any, name: str, default: Any, description: str, *,
            lo: float | None = None, hi: float | None = None, step: float = 0,
            choices: tuple[str, ...] | None = None, read_only: bool = False) -> Any:
    """Declare one parameter and return its value (after overrides from the command line).

    Args:
        node: the rclpy node.
        name: parameter name.
        default: default value; its Python type fixes the parameter type.
        description: what it is, with units.
        lo, hi, step: inclusive numeric range (both or neither).
        choices: allowed string values (enforced by :func:`enforce_choices`).
        read_only: reject changes after start-up.
    """
    extra = ''
    if choices:
        extra = f" (one of: {', '.join(choices)})"
    desc = ParameterDescriptor(name=name, description=description + extra, read_only=read_only)
    if lo is not None and hi is not None:
        if isinstance(default, bool):
            raise TypeError('booleans take no range')
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                               step=int(step))]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi),
                                                            step=float(step))]
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(choices)
        node._dmdsm_choices = getattr(node, '_dmdsm_choices', {})
        node._dmdsm_choices[name] = tuple(choices)
    value = node.declare_parameter(name, default, desc).value
    if choices and value not in choices:
        raise ValueError(f'parameter {name!r} must be one of {choices}, got {value!r}')
    return value


def enforce_choices(node: Any) -> None:
    """Install a set-parameters callback rejecting string values outside their choices."""
    choices: dict[str, tuple[str, ...]] = getattr(node, '_dmdsm_choices', {})

    def check(params: list[Any]) -> SetParametersResult:
        for p in params:
            allowed = choices.get(p.name)
            if allowed is not None and p.value not in allowed:
                return SetParametersResult(
                    successful=False,
                    reason=f'{p.name} must be one of {", ".join(allowed)}, got {p.value!r}')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check)
