"""Vehicle constants (mass, inertia, reference geometry) and their parameter-file form.

The same YAML parameter file serves every node and the command line::

    /**:
      ros__parameters:
        vehicle: {mass: 25.0, ixx: 2.1, ..., air_density: 1.19}

Inertias are in aerospace body axes (x forward, y right, z down); ``ixz`` is +∫xz dm as it
appears in the inertia matrix [[Ixx, 0, -Ixz], [0, Iyy, 0], [-Ixz, 0, Izz]].
"""

from dataclasses import asdict, dataclass, fields
import math
from pathlib import Path
from typing import Any, Mapping

import yaml

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.atmosphere import isa_density

SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)   # libyaml's, when PyYAML has it


@dataclass(frozen=True)
class Vehicle:
    """Rigid-body and reference constants of one aircraft (SI units)."""

    mass: float          # kg
    ixx: float           # kg·m²
    iyy: float           # kg·m²
    izz: float           # kg·m²
    ixz: float           # kg·m²
    wing_area: float     # S, m²
    chord: float         # mean aerodynamic chord c̄, m
    span: float          # b, m
    air_density: float = 0.0  # kg/m³; 0.0 means ISA density at the odometry altitude

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ConfigError(f'vehicle.{f.name} must be a number, got {value!r}')
            if not math.isfinite(value):
                raise ConfigError(f'vehicle.{f.name} must be finite, got {value!r}')
            if f.name in ('ixz', 'air_density'):
                continue
            if value <= 0.0:
                raise ConfigError(f'vehicle.{f.name} must be positive, got {value!r}')
        if self.air_density < 0.0:
            raise ConfigError('vehicle.air_density must be >= 0 (0 = ISA), '
                              f'got {self.air_density!r}')
        if self.ixx * self.izz - self.ixz ** 2 <= 0.0:
            raise ConfigError('vehicle.ixz is too large: Ixx·Izz - Ixz² must be positive')

    def density(self, altitude_m: 'float | Any') -> 'float | Any':
        """Air density (kg/m³): the fixed value, or ISA at the given altitude when it is 0."""
        if self.air_density > 0.0:
            return self.air_density
        return isa_density(altitude_m)

    def to_parameters(self) -> dict[str, float]:
        """Return the constants as a flat ``{name: value}`` dict (the ``vehicle`` block)."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'Vehicle':
        """Build from a ``vehicle`` block; unknown keys are ignored, missing ones named."""
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in values and n != 'air_density']
        if missing:
            listed = ', '.join(f'vehicle.{n}' for n in missing)
            raise ConfigError(f'vehicle parameter(s) missing: {listed}')
        kwargs = {n: values[n] for n in names if n in values}
        for key, value in kwargs.items():
            if isinstance(value, int) and not isinstance(value, bool):
                kwargs[key] = float(value)
        return cls(**kwargs)


def parameter_block(document: Any, path: 'str | Path' = '<parameters>') -> dict[str, Any]:
    """Merge the ``ros__parameters`` of every node entry of a ROS 2 parameter-file document."""
    if not isinstance(document, dict):
        raise ConfigError(f'{path}: not a ROS 2 parameter file (expected a mapping at top level)')
    merged: dict[str, Any] = {}
    for entry in document.values():
        if isinstance(entry, dict) and isinstance(entry.get('ros__parameters'), dict):
            _deep_merge(merged, entry['ros__parameters'])
    if not merged:
        raise ConfigError(f'{path}: no "ros__parameters" block found')
    return merged


def _deep_merge(into: dict[str, Any], new: Mapping[str, Any]) -> None:
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _deep_merge(into[key], value)
        else:
            into[key] = value


def read_parameter_document(path: 'str | Path') -> Any:
    """The parsed YAML of a parameter file; ConfigError naming the file if it cannot be read."""
    p = Path(path)
    try:
        return yaml.load(p.read_text(), Loader=SAFE_LOADER)
    except FileNotFoundError:
        raise ConfigError(f'{p}: parameter file not found') from None
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'{p}: cannot read parameter file ({exc})') from None


def load_parameter_file(path: 'str | Path') -> dict[str, Any]:
    """Read a ROS 2 YAML parameter file and return its merged parameter tree."""
    return parameter_block(read_parameter_document(path), path)


def load_vehicle(path: 'str | Path') -> Vehicle:
    """Read the ``vehicle`` block of a ROS 2 parameter file."""
    block = load_parameter_file(path).get('vehicle')
    if not isinstance(block, dict):
        raise ConfigError(f'{path}: no "vehicle" block in ros__parameters')
    try:
        return Vehicle.from_mapping(block)
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None
