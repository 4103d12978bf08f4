"""Declare and validate node parameters from one spec list.

Each :class:`ParameterSpec` becomes a typed parameter with a ``ParameterDescriptor`` (description,
range, read-only). Values are checked at start-up and on every ``set_parameters`` call, by the spec
itself (range, choices) and by the node's group checks, which build the core objects
(:class:`~aero_sysid.sampling.vehicle.Vehicle`, sampler and training configs) so their own
validation is reused. A refusal names the parameter; at start-up it is a :class:`ConfigError`,
which the node's ``main`` logs as one line before exiting non-zero.
"""

from dataclasses import dataclass, fields
import math
from pathlib import Path
import re
from typing import Any, Callable, Mapping, Optional, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.differentiation import MODES
from aero_sysid.sampling.sampler import SamplerConfig
from aero_sysid.sampling.samples import ALL_COEFFICIENTS, CONTROL_INPUTS, KINEMATIC_INPUTS
from aero_sysid.sampling.vehicle import read_parameter_document, Vehicle

_TYPE_WORDS = {
    Parameter.Type.BOOL: 'a bool', Parameter.Type.INTEGER: 'an integer',
    Parameter.Type.DOUBLE: 'a double', Parameter.Type.STRING: 'a string',
    Parameter.Type.STRING_ARRAY: 'a list of strings',
    Parameter.Type.DOUBLE_ARRAY: 'a list of doubles',
    Parameter.Type.INTEGER_ARRAY: 'a list of integers',
}


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: name, typed default, description and constraints.

    ``default`` None means the value must be supplied (then ``type`` gives its type);
    ``minimum``/``maximum`` bound numbers (inclusive); ``choices`` restricts a string, or each
    element of a string list; ``read_only`` parameters can only be set at start-up.
    """

    name: str
    default: Any
    description: str
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    type: Optional[Parameter.Type] = None

    @property
    def kind(self) -> Parameter.Type:
        """The parameter's ROS type."""
        if self.type is not None:
            return self.type
        return Parameter.Type.from_parameter_value(self.default)

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` advertised for this parameter."""
        d = ParameterDescriptor(name=self.name, type=self.kind.value,
                                description=self.description, read_only=self.read_only)
        if self.choices:
            d.additional_constraints = 'one of: ' + ', '.join(self.choices)
        if self.minimum is not None or self.maximum is not None:
            lo = -math.inf if self.minimum is None else self.minimum
            hi = math.inf if self.maximum is None else self.maximum
            if self.kind == Parameter.Type.DOUBLE:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
            elif self.kind == Parameter.Type.INTEGER:
                d.integer_range = [IntegerRange(from_value=int(max(lo, -2 ** 62)),
                                                to_value=int(min(hi, 2 ** 62)), step=1)]
        return d

    def range_text(self) -> str:
        """The numeric bounds in words, e.g. ``must be within [0, 5]``."""
        if self.minimum is not None and self.maximum is not None:
            return f'must be within [{self.minimum:g}, {self.maximum:g}]'
        if self.minimum is not None:
            return f'must be >= {self.minimum:g}'
        return f'must be <= {self.maximum:g}'

    def problem(self, value: Any) -> Optional[str]:
        """Why ``value`` is not acceptable (a text naming the parameter), or None.

        Numeric bounds are not checked here: rclpy applies the descriptor's range first.
        """
        if isinstance(value, float) and not math.isfinite(value):
            return f'{self.name}: must be finite, got {value!r}'
        if self.choices and isinstance(value, str) and value not in self.choices:
            return f'{self.name}: must be one of {", ".join(self.choices)}, got {value!r}'
        if self.kind == Parameter.Type.STRING_ARRAY:
            items = list(value)
            if not items:
                return f'{self.name}: must not be empty'
            if len(set(items)) != len(items):
                return f'{self.name}: has duplicates ({", ".join(items)})'
            unknown = [v for v in items if self.choices and v not in self.choices]
            if unknown:
                return (f'{self.name}: unknown name(s) {", ".join(unknown)} '
                        f'(known: {", ".join(self.choices)})')
        return None


# Descriptions of the vehicle block; the names come from the Vehicle dataclass itself.
_VEHICLE_TEXT = {
    'mass': 'vehicle mass, kg',
    'ixx': 'roll moment of inertia Ixx, kg·m², aerospace body axes (x fwd, y right, z down)',
    'iyy': 'pitch moment of inertia Iyy, kg·m²',
    'izz': 'yaw moment of inertia Izz, kg·m²',
    'ixz': 'product of inertia +∫xz dm, kg·m², aerospace body axes (enters the inertia '
           'matrix as -Ixz)',
    'wing_area': 'reference wing area S, m²',
    'chord': 'mean aerodynamic chord c̄, m',
    'span': 'wing span b, m',
    'air_density': 'air density, kg/m³; 0.0 = ISA density at the odometry altitude',
}

VEHICLE_SPECS = tuple(
    ParameterSpec(f'vehicle.{f.name}', 0.0 if f.name == 'air_density' else None,
                  _VEHICLE_TEXT[f.name], read_only=True, type=Parameter.Type.DOUBLE)
    for f in fields(Vehicle))


def vehicle_from(values: Mapping[str, Any]) -> Vehicle:
    """Build the Vehicle from the ``vehicle.*`` parameters (its own validation names the field)."""
    prefix = 'vehicle.'
    return Vehicle.from_mapping({k[len(prefix):]: v for k, v in values.items()
                                 if k.startswith(prefix)})


# Optional topics: 'auto' uses one from its first message on, 'require' waits for it, 'ignore'.
_OPTIONAL_TOPIC = {'auto': None, 'require': True, 'ignore': False}
_DEFAULT_SAMPLER = SamplerConfig()

SAMPLER_SPECS = (
    ParameterSpec('sampler.inputs', list(_DEFAULT_SAMPLER.inputs),
                  'model input names, in order (controls by their JointState name)',
                  choices=KINEMATIC_INPUTS + CONTROL_INPUTS, read_only=True),
    ParameterSpec('sampler.coefficients', list(_DEFAULT_SAMPLER.coefficients),
                  'coefficient (model output) names, in order', choices=ALL_COEFFICIENTS,
                  read_only=True),
    ParameterSpec('sampler.differentiator', _DEFAULT_SAMPLER.differentiator,
                  'rate differentiation: causal (no delay, live) or centred '
                  '((window - 1) / 2 samples of delay)', choices=MODES, read_only=True),
    ParameterSpec('sampler.window', _DEFAULT_SAMPLER.window,
                  'Savitzky-Golay window, samples (odd, >= order + 2)', minimum=3,
                  read_only=True),
    ParameterSpec('sampler.order', _DEFAULT_SAMPLER.order,
                  'Savitzky-Golay polynomial degree', minimum=1, read_only=True),
    ParameterSpec('sampler.max_gap', _DEFAULT_SAMPLER.max_gap,
                  'largest gap between a sample and the records interpolated onto it, s',
                  minimum=0.0),
    ParameterSpec('sampler.max_future', _DEFAULT_SAMPLER.max_future,
                  'how far a stamp may lead the newest accepted one, s', minimum=0.0),
    ParameterSpec('sampler.max_wait', _DEFAULT_SAMPLER.max_wait,
                  'data time a sample waits for a silent stream, s', minimum=0.0),
    ParameterSpec('sampler.jump_threshold', _DEFAULT_SAMPLER.jump_threshold,
                  'a stamp stepping back more than this (s) on a topic, confirmed by the IMU '
                  'stream, is a jump of the sender clock: the sampler resets', minimum=0.0),
    ParameterSpec('sampler.min_airspeed', _DEFAULT_SAMPLER.min_airspeed,
                  'samples below this airspeed are dropped, m/s', minimum=0.0),
    ParameterSpec('sampler.max_alpha', _DEFAULT_SAMPLER.max_alpha,
                  'samples beyond this |angle of attack| are dropped, rad',
                  minimum=0.0, maximum=math.pi),
    ParameterSpec('sampler.max_beta', _DEFAULT_SAMPLER.max_beta,
                  'samples beyond this |sideslip| are dropped, rad',
                  minimum=0.0, maximum=math.pi / 2),
    ParameterSpec('sampler.min_dynamic_pressure', _DEFAULT_SAMPLER.min_dynamic_pressure,
                  'samples below this dynamic pressure are dropped, Pa', minimum=0.0),
    ParameterSpec('sampler.max_specific_force', _DEFAULT_SAMPLER.max_specific_force,
                  'IMU messages with a larger |specific force| are dropped (a glitch), m/s²; '
                  'checked when coefficients are computed', minimum=0.0),
    ParameterSpec('sampler.air_velocity', 'auto',
                  'air_velocity topic: auto (use it once it arrives), require, ignore',
                  choices=tuple(_OPTIONAL_TOPIC), read_only=True),
    ParameterSpec('sampler.thrust', 'auto',
                  'thrust topic (subtracted when used): auto, require, ignore',
                  choices=tuple(_OPTIONAL_TOPIC), read_only=True),
)


def sampler_config_from(values: Mapping[str, Any], *,
                        with_coefficients: bool = True) -> SamplerConfig:
    """Build the SamplerConfig from the ``sampler.*`` parameters (its validation names them)."""
    prefix = 'sampler.'
    fields_ = {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}
    fields_['inputs'] = tuple(fields_['inputs'])
    fields_['coefficients'] = tuple(fields_['coefficients'])
    fields_['use_air_velocity'] = _OPTIONAL_TOPIC[fields_.pop('air_velocity')]
    fields_['use_thrust'] = _OPTIONAL_TOPIC[fields_.pop('thrust')]
    return SamplerConfig(**fields_, with_coefficients=with_coefficients)


def parameter_file_values(path: 'str | Path', node_name: str,
                          specs: Sequence[ParameterSpec]) -> dict[str, Any]:
    """The values of ``specs`` a node called ``node_name`` would get from a parameter file.

    As ROS applies them: the ``/**`` section, then the node's own section (which wins); nested
    keys are joined with dots (``vehicle: {mass: 28.0}`` is ``vehicle.mass``). Parameters the
    file does not set keep their defaults; required ones (default None) are left out.

    Raises:
        ConfigError: the file cannot be read or is not a ROS 2 parameter file.
    """
    p = Path(path)
    document = read_parameter_document(p)
    if not isinstance(document, dict):
        raise ConfigError(f'{p}: not a ROS 2 parameter file (expected a mapping at top level)')
    flat: dict[str, Any] = {}
    for key in ('/**', node_name, '/' + node_name):
        entry = document.get(key)
        if isinstance(entry, dict) and isinstance(entry.get('ros__parameters'), dict):
            _flatten(entry['ros__parameters'], '', flat)
    values = {s.name: s.default for s in specs if s.default is not None}
    names = {s.name for s in specs}
    values.update({k: v for k, v in flat.items() if k in names})
    return values


def _flatten(tree: Mapping[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for key, value in tree.items():
        if isinstance(value, dict):
            _flatten(value, f'{prefix}{key}.', out)
        else:
            out[f'{prefix}{key}'] = value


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
        """Current value of every declared parameter that has one."""
        out: dict[str, Any] = {}
        for name in self._specs:
            try:
                out[name] = self._node.get_parameter(name).value
            except ParameterUninitializedException:
                continue
        return out

    def __getitem__(self, name: str) -> Any:
        """Current value of one parameter."""
        return self._node.get_parameter(name).value

    def _declare(self, spec: ParameterSpec) -> None:
        default = spec.kind if spec.default is None else spec.default
        try:
            self._node.declare_parameter(spec.name, default, spec.descriptor())
        except InvalidParameterTypeException as exc:
            got = re.search(r"to '(.*)' of type '(\w+)'", str(exc))
            detail = f', got {got.group(2).lower()} {got.group(1)}' if got else ''
            if got and got.group(2) == 'INTEGER' and spec.kind == Parameter.Type.DOUBLE:
                detail += f' (write {got.group(1)}.0)'
            raise ConfigError(f'{spec.name}: expected {_TYPE_WORDS.get(spec.kind, spec.kind.name)}'
                              f'{detail}') from None
        except InvalidParameterValueException as exc:
            raise ConfigError(_declare_reason(spec, str(exc))) from None

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            spec = self._specs.get(p.name)
            if spec is None or p.type_ == Parameter.Type.NOT_SET:
                continue
            reason = spec.problem(p.value)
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


def _declare_reason(spec: ParameterSpec, text: str) -> str:
    """One line naming the parameter from rclpy's InvalidParameterValueException text."""
    text = text.removesuffix(f': {spec.name}')
    value = re.match(r'Invalid parameter value \((.*)\) for parameter', text)
    reason = text.split('Reason: ', 1)[-1]
    if reason.startswith(f'{spec.name}:'):
        return reason
    if 'out of range' in reason:
        return f'{spec.name}: {spec.range_text()}, got {value.group(1) if value else "?"}'
    return f'{spec.name}: {reason}'
