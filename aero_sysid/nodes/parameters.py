"""Declare and validate node parameters from the ROS-free specs of :mod:`aero_sysid.parameters`.

Each :class:`~aero_sysid.parameters.ParameterSpec` becomes a typed parameter with a
``ParameterDescriptor`` (description, range, read-only). Values are checked at start-up and on
every ``set_parameters`` call, by the spec itself (type, range, choices) and by the node's group
checks, which build the core objects (vehicle, sampler and training configs) so their own
validation is reused. An integer is accepted where a double is expected, as on the command line.
A refusal names the parameter; at start-up it is a :class:`ConfigError`, which the node's
``main`` logs as one line before exiting non-zero.
"""

import math
from typing import Any, Callable, Mapping, Optional, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from aero_sysid.errors import ConfigError
from aero_sysid.parameters import ParameterSpec, resolve_axes


def parameter_type(spec: ParameterSpec) -> Parameter.Type:
    """The rclpy type of a spec's kind ('double' → ``Parameter.Type.DOUBLE``)."""
    return Parameter.Type[spec.kind.upper()]


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` advertised for a spec."""
    kind = parameter_type(spec)
    d = ParameterDescriptor(name=spec.name, type=kind.value, description=spec.description,
                            read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.minimum is not None or spec.maximum is not None:
        lo = -math.inf if spec.minimum is None else spec.minimum
        hi = math.inf if spec.maximum is None else spec.maximum
        if kind == Parameter.Type.DOUBLE:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                         to_value=float(hi), step=0.0)]
        elif kind == Parameter.Type.INTEGER:
            d.integer_range = [IntegerRange(from_value=int(max(lo, -2 ** 62)),
                                            to_value=int(min(hi, 2 ** 62)), step=1)]
    return d


class NodeParameters:
    """The declared parameters of one node, validated at start-up and on every change.

    ``checks`` receive the full ``{name: value}`` mapping (current values with the proposed
    changes applied) and raise ConfigError to refuse it. ``on_change`` is called with the names
    of accepted changes after they are applied.

    Raises:
        ConfigError: at construction, naming the first parameter whose value is refused.
    """

    def __init__(self, node: Node, specs: Sequence[ParameterSpec],
                 checks: Sequence[Callable[[Mapping[str, Any]], object]] = (),
                 on_change: Optional[Callable[[set[str]], None]] = None) -> None:
        self._node = node
        self._specs = {s.name: s for s in specs}
        self._checks = tuple(checks)
        self._declared = False
        node.add_on_set_parameters_callback(self._validate)
        for spec in specs:
            self._declare(spec)
        self._declared = True
        values = self.values()
        for check in self._checks:
            check(values)
        if on_change is not None:
            node.add_post_set_parameters_callback(
                lambda params: on_change({p.name for p in params if p.name in self._specs}))

    def values(self) -> dict[str, Any]:
        """Current value of every declared parameter that has one (``sampler.axes`` resolved)."""
        out: dict[str, Any] = {}
        for name in self._specs:
            try:
                out[name] = self._node.get_parameter(name).value
            except ParameterUninitializedException:
                continue
        return resolve_axes(out) if 'sampler.axes' in out else out

    def __getitem__(self, name: str) -> Any:
        """Current value of one parameter."""
        return self._node.get_parameter(name).value

    def _declare(self, spec: ParameterSpec) -> None:
        # rclpy keeps a node's overrides (parameter files, -p) in Node._parameter_overrides and
        # would refuse an integer for a double with a type exception; the spec types the
        # override instead, with the command line's rules, and the node declares that value.
        override = self._node._parameter_overrides.get(spec.name)
        if override is not None and override.type_ != Parameter.Type.NOT_SET:
            value = spec.coerce(override.value)
            reason = spec.problem(value)
            if reason:
                raise ConfigError(reason)
        elif spec.default is not None:
            value = spec.default
        else:
            value = parameter_type(spec)
        try:
            self._node.declare_parameter(spec.name, value, descriptor(spec), ignore_override=True)
        except InvalidParameterTypeException:
            raise ConfigError(f'{spec.name}: expected {spec.kind}') from None

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            spec = self._specs.get(p.name)
            if spec is None or p.type_ == Parameter.Type.NOT_SET:
                continue
            try:
                reason = spec.problem(spec.coerce(p.value))
            except ConfigError as exc:
                reason = str(exc)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        if self._declared:
            proposed = self.values()
            proposed.update({p.name: p.value for p in params if p.name in self._specs})
            for check in self._checks:
                try:
                    check(proposed)
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)
