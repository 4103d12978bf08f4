"""Vehicle constants (mass, inertia, reference geometry) and their parameter-file form.

The constants come from the ``vehicle`` block of the ROS 2 parameter file that serves every node
and the command line (read by :func:`aero_sysid.parameters.load_vehicle`)::

    /**:
      ros__parameters:
        vehicle: {mass: 25.0, ixx: 2.1, ..., air_density: 1.19}

Inertias are in aerospace body axes (x forward, y right, z down); ``ixz`` is +∫xz dm as it
appears in the inertia matrix [[Ixx, 0, -Ixz], [0, Iyy, 0], [-Ixz, 0, Izz]].
"""

from dataclasses import asdict, dataclass, fields
import math
from typing import Any, Mapping

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.atmosphere import isa_density

# Physically sensible ranges (low, high, unit) of the positive constants: from a 1 g micro air
# vehicle to ten times the heaviest aircraft flown (An-225, 6.4e5 kg). Values outside them are
# typing errors, and would overflow the dynamic pressure and force arithmetic downstream.
RANGES = {
    'mass': (1e-3, 1e7, 'kg'),
    'ixx': (1e-9, 1e10, 'kg·m²'), 'iyy': (1e-9, 1e10, 'kg·m²'), 'izz': (1e-9, 1e10, 'kg·m²'),
    'wing_area': (1e-4, 1e4, 'm²'),
    'chord': (1e-3, 1e3, 'm'), 'span': (1e-3, 1e3, 'm'),
}
MAX_AIR_DENSITY = 100.0   # kg/m³; sea level is 1.225, Venus's surface about 65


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
            low, high, unit = RANGES[f.name]
            if not low <= value <= high:
                raise ConfigError(f'vehicle.{f.name} = {value!r} is outside the physically '
                                  f'sensible range {low:g}..{high:g} {unit}')
        if not abs(self.ixz) <= RANGES['ixx'][1]:
            raise ConfigError(f'vehicle.ixz = {self.ixz!r} is outside the physically sensible '
                              f'range -{RANGES["ixx"][1]:g}..{RANGES["ixx"][1]:g} kg·m²')
        if self.air_density < 0.0:
            raise ConfigError('vehicle.air_density must be >= 0 (0 = ISA), '
                              f'got {self.air_density!r}')
        if self.air_density > MAX_AIR_DENSITY:
            raise ConfigError(f'vehicle.air_density = {self.air_density!r} is outside the '
                              f'physically sensible range 0..{MAX_AIR_DENSITY:g} kg/m³')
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


@dataclass(frozen=True)
class SensorGeometry:
    """Where the IMU and the air-data sensor sit, and the vane's upwash (optional vehicle keys).

    ``imu_position`` and ``air_data_position``: the sensor relative to the centre of gravity,
    base_link FLU (m), as ``vehicle.imu_position``/``vehicle.air_data_position`` in the file;
    ``upwash``: the vane reads ``upwash`` × the local angle of attack (``vehicle.upwash``, 1: no
    upwash).
    """

    imu_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    air_data_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upwash: float = 1.0

    def __post_init__(self) -> None:
        for name in ('imu_position', 'air_data_position'):
            value = getattr(self, name)
            numbers = isinstance(value, (list, tuple)) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            if not numbers or len(value) != 3 or not all(map(math.isfinite, value)):
                raise ConfigError(f'vehicle.{name} must be three finite numbers [x, y, z] '
                                  f'(m, base_link), got {value!r}')
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if not isinstance(self.upwash, (int, float)) or isinstance(self.upwash, bool) \
                or not math.isfinite(self.upwash) or not 0.1 <= self.upwash <= 10.0:
            raise ConfigError(f'vehicle.upwash must be a number within [0.1, 10], '
                              f'got {self.upwash!r}')
        object.__setattr__(self, 'upwash', float(self.upwash))

    @property
    def imu_frd(self) -> tuple[float, float, float]:
        """IMU position relative to the CG, body FRD (m)."""
        x, y, z = self.imu_position
        return (x, -y, -z)

    @property
    def air_data_frd(self) -> tuple[float, float, float]:
        """Air-data sensor position relative to the CG, body FRD (m)."""
        x, y, z = self.air_data_position
        return (x, -y, -z)

    @property
    def is_identity(self) -> bool:
        """Whether no air-data correction applies (sensor at the CG, no upwash)."""
        return self.air_data_position == (0.0, 0.0, 0.0) and self.upwash == 1.0

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'SensorGeometry':
        """The optional keys of a ``vehicle`` block (absent ones: at the CG, no upwash)."""
        return cls(**{f.name: values[f.name] for f in fields(cls) if f.name in values})
