"""ROS 2 parameters without ROS: specs, the one parameter-file reader, its type rules, builders.

The nodes declare these specs with descriptors (:mod:`aero_sysid.nodes.parameters`); the command
line reads the same file through :func:`node_values`, so both see the same values:

* **Types** are inferred as rcl's YAML parser does (checked against rclpy 7.1.6): a quoted scalar
  is a string; a plain one is a bool (``true``, ``yes``, ``on``, ``y`` ... in three spellings), an
  integer (C ``strtol`` base 0: ``28``, ``0x10``, ``017`` = 15), a double (C ``strtod``:
  ``18e-1``, ``.5``, ``inf``), else a string. A list holds one type. An integer is accepted where
  a double is expected, as :func:`coerce` does for the nodes too.
* **Precedence** as rclpy applies a file to a node: the ``/**`` section, then the node's own
  section (``name``, ``/name``, ``/ns/name`` or nested ``ns: {name: ...}``), which wins. A
  ``-p name:=value`` on a node's command line sits with ``/**``: a node section in a file beats
  it, so shipped files keep node sections free of what a user sets with ``-p``.
* **Bounds**: regular files of at most :data:`MAX_FILE_BYTES`, UTF-8, no recursive aliases;
  every malformed file is one :class:`~aero_sysid.errors.ConfigError` line naming file and key.
"""

from dataclasses import dataclass, fields
import math
from pathlib import Path
import re
from typing import Any, Mapping, Optional, Sequence

import yaml

from aero_sysid.atomic_file import read_regular_file
from aero_sysid.errors import ConfigError
from aero_sysid.sampling.differentiation import MODES
from aero_sysid.sampling.sampler import SamplerConfig
from aero_sysid.sampling.samples import ALL_COEFFICIENTS, AXES, MODEL_INPUTS
from aero_sysid.sampling.vehicle import SensorGeometry, Vehicle

# A vehicle file is a few kB; 1 MiB leaves a hundred times that for comments and node sections.
MAX_FILE_BYTES = 1 << 20
KINDS = ('bool', 'integer', 'double', 'string',
         'bool_array', 'integer_array', 'double_array', 'string_array')
_WORDS = {'bool': 'a bool', 'integer': 'an integer', 'double': 'a double', 'string': 'a string',
          'bool_array': 'a list of bools', 'integer_array': 'a list of integers',
          'double_array': 'a list of doubles', 'string_array': 'a list of strings'}

_TRUE = {'y', 'Y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'}
_FALSE = {'n', 'N', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'}
_INTEGER = re.compile(r'[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_DOUBLE = re.compile(r'[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)', re.IGNORECASE)
_YAML_SPECIAL = re.compile(r'[+-]?\.(inf|Inf|INF)|\.(nan|NaN|NAN)')
_STR_TAG = 'tag:yaml.org,2002:str'
_BASE_LOADER = getattr(yaml, 'CBaseLoader', yaml.BaseLoader)   # libyaml's, when PyYAML has it


def kind_of(value: Any) -> str:
    """The parameter kind of a Python value (``28.0`` → 'double', ``['a']`` → 'string_array')."""
    scalar = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}
    if isinstance(value, (list, tuple)):
        inner = {scalar.get(type(v)) for v in value}
        if len(inner) == 1 and None not in inner:
            return f'{inner.pop()}_array'
        raise ConfigError(f'a parameter list holds one type, got {value!r}')
    if type(value) not in scalar:
        raise ConfigError(f'not a parameter value: {value!r}')
    return scalar[type(value)]


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: name, typed default, description and constraints.

    ``default`` None means the value must be supplied (then ``kind`` gives its type);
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
    kind: str = ''

    def __post_init__(self) -> None:
        if not self.kind:
            object.__setattr__(self, 'kind', kind_of(self.default))
        if self.kind not in KINDS:
            raise ValueError(f'{self.name}: unknown parameter kind {self.kind!r}')

    def range_text(self) -> str:
        """The numeric bounds in words, e.g. ``must be within [0, 5]``."""
        if self.minimum is not None and self.maximum is not None:
            return f'must be within [{self.minimum:g}, {self.maximum:g}]'
        if self.minimum is not None:
            return f'must be >= {self.minimum:g}'
        return f'must be <= {self.maximum:g}'

    def coerce(self, value: Any) -> Any:
        """``value`` as this parameter's kind (an integer becomes a double where one is expected).

        Raises:
            ConfigError: naming the parameter, for a value of another type.
        """
        try:
            found = kind_of(value)
        except ConfigError:
            found = 'mixed list'
        if found == self.kind:
            return list(value) if self.kind.endswith('_array') else value
        if self.kind == 'double' and found == 'integer':
            return float(value)
        if self.kind == 'double_array' and found == 'integer_array':
            return [float(v) for v in value]
        if self.kind.endswith('_array') and isinstance(value, list) and not value:
            return []
        shown = f'"{value}"' if isinstance(value, str) else repr(value)
        raise ConfigError(f'{self.name}: expected {_WORDS[self.kind]}, got {found} {shown}')

    def problem(self, value: Any) -> Optional[str]:
        """Why ``value`` (of this kind) is not acceptable, naming the parameter, or None."""
        if isinstance(value, float) and not math.isfinite(value):
            return f'{self.name}: must be finite, got {value!r}'
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if ((self.minimum is not None and value < self.minimum)
                    or (self.maximum is not None and value > self.maximum)):
                return f'{self.name}: {self.range_text()}, got {value!r}'
        if self.choices and isinstance(value, str) and value not in self.choices:
            return f'{self.name}: must be one of {", ".join(self.choices)}, got {value!r}'
        if self.kind == 'string_array':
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
                  _VEHICLE_TEXT[f.name], read_only=True, kind='double')
    for f in fields(Vehicle))

# Sensor positions (offline commands; the live nodes take the sensors to be at the CG).
GEOMETRY_SPECS = (
    ParameterSpec('vehicle.imu_position', [0.0, 0.0, 0.0],
                  'IMU relative to the CG, base_link (m)', read_only=True, kind='double_array'),
    ParameterSpec('vehicle.air_data_position', [0.0, 0.0, 0.0],
                  'air-velocity/vane sensor relative to the CG, base_link (m)', read_only=True,
                  kind='double_array'),
    ParameterSpec('vehicle.upwash', 1.0, 'the vane reads upwash × the local angle of attack',
                  read_only=True, kind='double'),
)


def vehicle_from(values: Mapping[str, Any]) -> Vehicle:
    """Build the Vehicle from the ``vehicle.*`` parameters (its own validation names the field)."""
    prefix = 'vehicle.'
    return Vehicle.from_mapping({k[len(prefix):]: v for k, v in values.items()
                                 if k.startswith(prefix)})



def geometry_from(values: Mapping[str, Any]) -> SensorGeometry:
    """Build the SensorGeometry from the ``vehicle.*`` sensor positions (default: at the CG)."""
    names = {s.name for s in GEOMETRY_SPECS}
    return SensorGeometry.from_mapping({k.removeprefix('vehicle.'): v for k, v in values.items()
                                        if k in names})

# Optional topics: 'auto' uses one from its first message on, 'require' waits for it, 'ignore'.
_OPTIONAL_TOPIC = {'auto': None, 'require': True, 'ignore': False}
def sampler_specs(defaults: SamplerConfig = SamplerConfig()) -> tuple[ParameterSpec, ...]:
    """The ``sampler.*`` specs with ``defaults`` as their default values."""
    d = defaults
    return (
        ParameterSpec('sampler.axes', '',
                      'axis set choosing sampler.inputs and sampler.coefficients (which it '
                      "overrides): longitudinal, lateral or full; '' = use those two as set",
                      choices=('',) + tuple(AXES), read_only=True),
        ParameterSpec('sampler.inputs', list(d.inputs),
                      'model input names, in order (controls by their JointState name)',
                      choices=MODEL_INPUTS, read_only=True),
        ParameterSpec('sampler.coefficients', list(d.coefficients),
                      'coefficient (model output) names, in order', choices=ALL_COEFFICIENTS,
                      read_only=True),
        ParameterSpec('sampler.differentiator', d.differentiator,
                      'rate differentiation: causal (no delay, live) or centred '
                      '((window - 1) / 2 samples of delay)', choices=MODES, read_only=True),
        ParameterSpec('sampler.window', d.window,
                      'Savitzky-Golay window, samples (odd, >= order + 2)', minimum=3,
                      read_only=True),
        ParameterSpec('sampler.order', d.order,
                      'Savitzky-Golay polynomial degree', minimum=1, read_only=True),
        ParameterSpec('sampler.window_s', d.window_s,
                      'Savitzky-Golay window in seconds, resolved from the measured IMU rate '
                      '(offline commands; 0 = use sampler.window)', minimum=0.0,
                      read_only=True),
        ParameterSpec('sampler.gap_periods', d.gap_periods,
                      "largest gap as a multiple of the slowest stream's median period "
                      '(offline commands; 0 = use sampler.max_gap)', minimum=0.0,
                      read_only=True),
        ParameterSpec('sampler.smoothing_s', d.smoothing_s,
                      'zero-phase smoothing of the inputs and coefficients over this span, s '
                      '(offline commands; 0 = none)', minimum=0.0, read_only=True),
        ParameterSpec('sampler.roll_gust', d.roll_gust,
                      "predict the unmeasured roll gust's bias of the p_hat slopes from the "
                      'measured vertical wind (offline commands, default true; false for air '
                      'without rotational gusts)', read_only=True),
        ParameterSpec('sampler.max_gap', d.max_gap,
                      'largest gap between a sample and the records interpolated onto it, s',
                      minimum=0.0),
        ParameterSpec('sampler.max_future', d.max_future,
                      'how far a stamp may lead the newest accepted one, s', minimum=0.0),
        ParameterSpec('sampler.max_wait', d.max_wait,
                      'data time a sample waits for a silent stream, s', minimum=0.0),
        ParameterSpec('sampler.jump_threshold', d.jump_threshold,
                      'a stamp stepping back more than this (s) on a topic, confirmed by the IMU '
                      'stream, is a jump of the sender clock: the sampler resets', minimum=0.0),
        ParameterSpec('sampler.min_airspeed', d.min_airspeed,
                      'samples below this airspeed are dropped, m/s', minimum=0.0),
        ParameterSpec('sampler.max_alpha', d.max_alpha,
                      'samples beyond this |angle of attack| are dropped, rad',
                      minimum=0.0, maximum=math.pi),
        ParameterSpec('sampler.max_beta', d.max_beta,
                      'samples beyond this |sideslip| are dropped, rad',
                      minimum=0.0, maximum=math.pi / 2),
        ParameterSpec('sampler.min_dynamic_pressure', d.min_dynamic_pressure,
                      'samples below this dynamic pressure are dropped, Pa', minimum=0.0),
        ParameterSpec('sampler.max_specific_force', d.max_specific_force,
                      'IMU messages with a larger |specific force| are dropped (a glitch), m/s²; '
                      'checked when coefficients are computed', minimum=0.0),
        ParameterSpec('sampler.air_velocity', 'auto',
                      'air_velocity topic: auto (use it once it arrives), require, ignore',
                      choices=tuple(_OPTIONAL_TOPIC), read_only=True),
        ParameterSpec('sampler.thrust', 'auto',
                      'thrust topic (subtracted when used): auto, require, ignore',
                      choices=tuple(_OPTIONAL_TOPIC), read_only=True),
)


# The estimator's (and replay's) live settings: the causal differentiator, no delay.
SAMPLER_SPECS = sampler_specs()
# The sampler node's and fit's defaults: training data, where delay does not matter and accuracy
# does, so the centred differentiator (a quadratic over 9 samples).
TRAINING_SAMPLER_SPECS = sampler_specs(SamplerConfig(differentiator='centred', window=9, order=2))


def sampler_config_from(values: Mapping[str, Any], *,
                        with_coefficients: bool = True) -> SamplerConfig:
    """Build the SamplerConfig from the ``sampler.*`` parameters (its validation names them)."""
    prefix = 'sampler.'
    fields_ = {k[len(prefix):]: v for k, v in resolve_axes(values).items()
               if k.startswith(prefix)}
    fields_.pop('axes', None)
    fields_['inputs'] = tuple(fields_['inputs'])
    fields_['coefficients'] = tuple(fields_['coefficients'])
    fields_['use_air_velocity'] = _OPTIONAL_TOPIC[fields_.pop('air_velocity')]
    fields_['use_thrust'] = _OPTIONAL_TOPIC[fields_.pop('thrust')]
    return SamplerConfig(**fields_, with_coefficients=with_coefficients)


def resolve_axes(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with ``sampler.inputs``/``coefficients`` set from a non-empty ``sampler.axes``.

    Raises:
        ConfigError: naming ``sampler.axes`` for an unknown axis set.
    """
    out = dict(values)
    axes = out.get('sampler.axes', '')
    if not axes:
        return out
    if axes not in AXES:
        raise ConfigError(f'sampler.axes: must be one of {", ".join(AXES)}, got {axes!r}')
    inputs, coefficients = AXES[axes]
    out['sampler.inputs'], out['sampler.coefficients'] = list(inputs), list(coefficients)
    return out


def with_model_names(values: Mapping[str, Any], path: 'str | Path', node_name: str,
                     inputs: Sequence[str], coefficients: Sequence[str]) -> dict[str, Any]:
    """``values`` with the model's ``inputs``/``coefficients`` where the file states neither.

    A file (``/**`` or ``node_name``'s section) that sets ``sampler.axes`` states both; one that
    sets ``sampler.inputs`` or ``sampler.coefficients`` states that one.
    """
    specs = [ParameterSpec('sampler.axes', None, '', kind='string'),
             ParameterSpec('sampler.inputs', None, '', kind='string_array'),
             ParameterSpec('sampler.coefficients', None, '', kind='string_array')]
    stated = set(node_values(path, node_name, specs))
    out = dict(values)
    if not out.get('sampler.axes'):
        if 'sampler.inputs' not in stated:
            out['sampler.inputs'] = list(inputs)
        if 'sampler.coefficients' not in stated:
            out['sampler.coefficients'] = list(coefficients)
    return out


# --- the parameter-file reader ------------------------------------------------------------------

def _scalar(node: yaml.ScalarNode) -> Any:
    """A scalar as rcl types it: quoted → str; plain → bool, int, double or str."""
    text = node.value
    if node.style in ("'", '"') or node.tag != _STR_TAG:
        return text
    if text in _TRUE or text in _FALSE:
        return text in _TRUE
    if _INTEGER.fullmatch(text):
        return int(text, 8) if re.fullmatch(r'[+-]?0[0-7]+', text) else int(text, 0)
    if _DOUBLE.fullmatch(text):
        return float(text)
    if _YAML_SPECIAL.fullmatch(text):   # YAML's .inf / .nan, which rcl also takes
        return float(text.replace('.', ''))
    return text


# Values built from one file at most: aliases could otherwise expand a 1 MiB file exponentially.
MAX_VALUES = 100_000


def _build(node: yaml.Node, where: str, active: set[int], budget: list[int]) -> Any:
    if id(node) in active:
        raise ConfigError(f'{where}: recursive alias')
    budget[0] -= 1
    if budget[0] < 0:
        raise ConfigError(f'more than {MAX_VALUES} values (aliases expanded)')
    if isinstance(node, yaml.ScalarNode):
        if node.value == '' and node.style not in ("'", '"'):
            raise ConfigError(f'{where}: no value')
        return _scalar(node)
    active.add(id(node))
    try:
        if isinstance(node, yaml.SequenceNode):
            items = [_build(n, f'{where}[{i}]', active, budget) for i, n in enumerate(node.value)]
            if len({type(v) for v in items}) > 1:
                raise ConfigError(f'{where}: a list must hold one type, got {items!r}')
            return items
        out: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise ConfigError(f'{where}: a key must be a plain name')
            key = key_node.value
            out[key] = _build(value_node, f'{where}.{key}' if where else key, active, budget)
        return out
    finally:
        active.discard(id(node))


def read_parameter_file(path: 'str | Path') -> dict[str, Any]:
    """The document of a ROS 2 parameter file, typed as rcl types it.

    Raises:
        ConfigError: one line naming the file (and key) that is missing, too large, not UTF-8,
            not YAML, recursive, or not a mapping of node sections.
    """
    p = Path(path)
    try:
        data = read_regular_file(p, MAX_FILE_BYTES)
    except FileNotFoundError:
        raise ConfigError(f'{p}: parameter file not found') from None
    except OSError as exc:
        reason = exc.strerror or str(exc).removeprefix(f'{p}: ')
        raise ConfigError(f'{p}: cannot read parameter file ({reason})') from None
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b'\n') + 1
        raise ConfigError(f'{p}: line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x})') \
            from None
    try:
        root = yaml.compose(text, Loader=_BASE_LOADER)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f'line {mark.line + 1}: ' if mark is not None else ''
        raise ConfigError(f'{p}: {where}not valid YAML ({exc.problem})') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{p}: not valid YAML ({str(exc).splitlines()[0]})') from None
    if not isinstance(root, yaml.MappingNode):
        raise ConfigError(f'{p}: not a ROS 2 parameter file (no node sections at top level)')
    try:
        document = _build(root, '', set(), [MAX_VALUES])
    except ConfigError as exc:
        raise ConfigError(f'{p}: {exc}') from None
    except RecursionError:
        raise ConfigError(f'{p}: nested too deeply') from None
    return document


def _sections(document: Mapping[str, Any], node_name: str, namespace: str) -> list[Any]:
    """The ``ros__parameters`` blocks that apply to the node, in the order rclpy applies them."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    own = {node_name, f'/{node_name}', f'{ns}/{node_name}'} if node_name else set()
    wildcard, specific = [], []
    for key, entry in document.items():
        if not isinstance(entry, dict):
            continue
        if 'ros__parameters' in entry:
            if key == '/**':
                wildcard.append(entry['ros__parameters'])
            elif key in own:
                specific.append(entry['ros__parameters'])
        elif node_name and key.strip('/') == ns.strip('/') and ns:
            inner = entry.get(node_name)
            if isinstance(inner, dict) and 'ros__parameters' in inner:
                specific.append(inner['ros__parameters'])
    return wildcard + specific


def _flatten(tree: Mapping[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for key, value in tree.items():
        if isinstance(value, dict):
            _flatten(value, f'{prefix}{key}.', out)
        else:
            out[f'{prefix}{key}'] = value


def node_values(path: 'str | Path', node_name: str, specs: Sequence[ParameterSpec], *,
                namespace: str = '/') -> dict[str, Any]:
    """The values of ``specs`` a node ``namespace/node_name`` gets from a parameter file.

    ``node_name`` '' takes the ``/**`` section alone. Parameters the file does not set keep
    their defaults; required ones (default None) are left out. Keys the package does not own
    are ignored.

    Raises:
        ConfigError: the file cannot be read (see :func:`read_parameter_file`), or a value has
            the wrong type or is out of range (naming the file and the parameter).
    """
    document = read_parameter_file(path)
    flat: dict[str, Any] = {}
    for block in _sections(document, node_name, namespace):
        if not isinstance(block, dict):
            raise ConfigError(f'{path}: ros__parameters must be a mapping')
        _flatten(block, '', flat)
    values = {s.name: s.default for s in specs if s.default is not None}
    for spec in specs:
        if spec.name in flat:
            try:
                value = spec.coerce(flat[spec.name])
            except ConfigError as exc:
                raise ConfigError(f'{path}: {exc}') from None
            reason = spec.problem(value)
            if reason:
                raise ConfigError(f'{path}: {reason}')
            values[spec.name] = value
    return resolve_axes(values) if 'sampler.axes' in values else values


def load_vehicle(path: 'str | Path', node_name: str = '') -> Vehicle:
    """The vehicle constants of a parameter file (``/**``, then ``node_name``'s section).

    Raises:
        ConfigError: naming the file and the missing or bad ``vehicle.*`` key.
    """
    values = node_values(path, node_name, VEHICLE_SPECS)
    try:
        return vehicle_from(values)
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None
