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
        default: default value; its Python type fixes the parameter type (an empty list,
            which has no element type for rclpy: a string array left unset, value None).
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
    if isinstance(default, list) and not default:
        from rclpy.parameter import Parameter

        default = Parameter.Type.STRING_ARRAY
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


# -- parameter tables shared by a node and the offline pipeline --------------------------------
class ParamSpec:
    """One parameter: default (its type fixes the parameter type), description with units,
    and a range or choices. Tables of these are declared by nodes (:func:`declare_table`) and
    validated identically by ``dmdsm process`` (:func:`resolve_table`)."""

    def __init__(self, default: Any, description: str, lo: float | None = None,
                 hi: float | None = None, choices: tuple[str, ...] | None = None,
                 read_only: bool = False) -> None:
        self.default = default
        self.description = description
        self.lo, self.hi, self.choices, self.read_only = lo, hi, choices, read_only

    def check(self, name: str, value: Any) -> Any:
        """Validate ``value`` for this parameter; returns it converted to the default's type.

        Raises:
            ValueError: wrong type, out of range, or not one of the choices.
        """
        typ = type(self.default)
        if typ is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if typ is list:
            if not isinstance(value, (list, tuple)):
                raise ValueError(f'parameter {name!r} must be a list, got {value!r}')
            value = list(value)
        elif not isinstance(value, typ) or (typ is not bool and isinstance(value, bool)):
            raise ValueError(f'parameter {name!r} must be {typ.__name__}, got {value!r}')
        if self.lo is not None and self.hi is not None and not self.lo <= value <= self.hi:
            raise ValueError(f'parameter {name!r} = {value!r} outside [{self.lo}, {self.hi}]')
        if self.choices is not None and value not in self.choices:
            raise ValueError(f'parameter {name!r} must be one of {self.choices}, got {value!r}')
        return value


def declare_table(node: Any, table: dict[str, ParamSpec]) -> dict[str, Any]:
    """Declare every parameter of ``table`` on ``node``; returns name -> value."""
    values = {}
    for name, spec in table.items():
        value = declare(node, name, spec.default, spec.description, lo=spec.lo, hi=spec.hi,
                        choices=spec.choices, read_only=spec.read_only)
        values[name] = spec.check(name, value)
    enforce_choices(node)
    return values


def resolve_table(table: dict[str, ParamSpec], overrides: dict[str, Any] | None = None
                  ) -> dict[str, Any]:
    """Defaults of ``table`` with ``overrides`` applied and validated like a node would.

    Raises:
        ValueError: an unknown parameter name or a bad value.
    """
    values = {name: spec.default for name, spec in table.items()}
    for name, value in (overrides or {}).items():
        if name not in table:
            raise ValueError(f'unknown parameter {name!r} (known: {", ".join(sorted(table))})')
        values[name] = table[name].check(name, value)
    return values


def load_params_file(path: str, node_name: str) -> dict[str, Any]:
    """``ros__parameters`` of ``node_name`` (or of ``/**``) from a ROS 2 parameter file."""
    import yaml

    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f'{path}: not a ROS 2 parameter file (expected a mapping)')
    out: dict[str, Any] = {}
    for key in ('/**', node_name, '/' + node_name):
        section = data.get(key)
        if isinstance(section, dict):
            out.update(section.get('ros__parameters', {}) or {})
    return out


def intake_period(default: float) -> ParamSpec:
    """The ``intake_period`` parameter of a node whose per-pulse inputs are taken by a
    :class:`dmdsm_common.node.PolledIntake`: one definition, the default per node."""
    return ParamSpec(default, 'period of taking what waits on the per-pulse input topics [s] '
                     '(a polling thread, not the executor: ~4x less CPU per message; adds at '
                     'most this much latency; after 10 ms without a message it waits for '
                     'one instead)', 0.0005, 1.0, read_only=True)


def cpu_priority(default: str) -> ParamSpec:
    """The ``cpu_priority`` parameter of a node (:func:`dmdsm_common.threads.set_process_priority`,
    applied at start-up to the whole process)."""
    from dmdsm_common.threads import CPU_PRIORITIES, REALTIME_PRIORITY

    return ParamSpec(default, "CPU scheduling of this node's threads: 'realtime' (Linux "
                     f'SCHED_RR priority {REALTIME_PRIORITY}: wakes up ahead of all normal work; '
                     'for the per-pulse path when the machine has headroom: on slow stretches '
                     'of a loaded 2-core machine its device -> driver hop stalled for seconds '
                     '(docs/performance.md); needs root or an '
                     "rtprio limit, else the node warns and runs at normal priority), 'idle' "
                     '(Linux SCHED_IDLE: runs only on a core normal work leaves free; falls '
                     "behind under a sustained load near the machine's capacity) or 'normal' "
                     '(as started)', choices=CPU_PRIORITIES,
                     read_only=True)


def apply_cpu_priority(node: Any, priority: str, shares_process: bool = False) -> str:
    """:func:`dmdsm_common.threads.set_process_priority` for ``node``'s process; returns the
    priority in effect. A platform or user that refuses it is logged (with how to allow it)
    and the node goes on at normal priority. ``shares_process``: other nodes run in this
    process (``stages``), whose priority is not one node's to set: left unapplied."""
    from dmdsm_common.threads import set_process_priority

    if priority == 'normal':
        return priority
    if shares_process:
        node.get_logger().info(f'cpu_priority {priority!r} not applied: this process hosts '
                               'other nodes too; it runs at normal priority')
        return 'normal'
    try:
        set_process_priority(priority)
    except OSError as exc:
        node.get_logger().warning(f'cpu_priority {priority!r} not applied ({exc}); running '
                                  'at normal priority')
        return 'normal'
    return priority


#: ``intake_priority`` values: the intake thread at the process's priority, or real-time
INTAKE_PRIORITIES = ('normal', 'realtime')


def intake_priority(default: str) -> ParamSpec:
    """The ``intake_priority`` parameter of a node off the per-pulse path (msm_node,
    recorder_node) that takes the per-pulse topics with a
    :class:`dmdsm_common.node.PolledIntake`."""
    from dmdsm_common.threads import REALTIME_PRIORITY

    return ParamSpec(default, "CPU scheduling of this node's intake thread alone (it only moves "
                     "messages from DDS into the node's own queue): 'realtime' (Linux SCHED_RR "
                     f'priority {REALTIME_PRIORITY}) keeps this reader taking and acknowledging '
                     'every message while its workers fall behind, so that the backlog waits in '
                     "this node's queue and the RELIABLE writers of the per-pulse path are not "
                     'held back (their history fills when a reader stops acknowledging); needs '
                     "root or an rtprio limit, else a warning and normal priority; 'normal': "
                     'as the rest of the process', choices=INTAKE_PRIORITIES, read_only=True)


def apply_intake_priority(node: Any, intake: Any, priority: str) -> str:
    """Put ``intake``'s thread (a :class:`dmdsm_common.node.PolledIntake`) at ``priority``;
    returns the priority in effect. A refusal is logged with how to allow it and the
    thread stays as it is ('normal' returned)."""
    from dmdsm_common.threads import set_thread_priority

    if priority == 'normal':
        return priority
    try:
        set_thread_priority(intake.native_id, priority)
    except OSError as exc:
        node.get_logger().warning(f'intake_priority {priority!r} not applied ({exc}); the '
                                  'intake thread runs at the process priority')
        return 'normal'
    return priority


#: The bounded worker queue of a processing node (fusion_node, msm_node): one definition.
QUEUE_LIMIT = ParamSpec(1_000_000, 'most messages waiting for the worker; beyond it a message '
                        'is rejected and counted, never silently dropped', 1, 100_000_000,
                        read_only=True)
