"""International Standard Atmosphere (troposphere, below 11 km)."""

import numpy as np

SEA_LEVEL_DENSITY = 1.225     # kg/m³
SEA_LEVEL_TEMPERATURE = 288.15  # K
SEA_LEVEL_PRESSURE = 101325.0   # Pa
LAPSE_RATE = 0.0065             # K/m
GAS_CONSTANT = 287.05287        # J/(kg·K), dry air
GRAVITY = 9.80665               # m/s², standard gravity


def isa_density(altitude_m: 'float | np.ndarray') -> 'float | np.ndarray':
    """Air density (kg/m³) at geopotential altitude above mean sea level (m), valid to 11 km."""
    h = np.minimum(np.maximum(altitude_m, -500.0), 11000.0)
    temperature = SEA_LEVEL_TEMPERATURE - LAPSE_RATE * h
    exponent = GRAVITY / (LAPSE_RATE * GAS_CONSTANT) - 1.0
    return SEA_LEVEL_DENSITY * (temperature / SEA_LEVEL_TEMPERATURE) ** exponent


def density_from_air_data(pressure_pa: 'float | np.ndarray',
                          temperature_k: 'float | np.ndarray') -> 'float | np.ndarray':
    """Air density (kg/m³) of measured static pressure (Pa) and temperature (K): ρ = p/(R T)."""
    return np.asarray(pressure_pa, dtype=float) / (GAS_CONSTANT * np.asarray(temperature_k,
                                                                             dtype=float))


def isa_pressure(altitude_m: 'float | np.ndarray') -> 'float | np.ndarray':
    """Static pressure (Pa) of the ISA at geopotential altitude (m), valid to 11 km."""
    h = np.minimum(np.maximum(altitude_m, -500.0), 11000.0)
    temperature = SEA_LEVEL_TEMPERATURE - LAPSE_RATE * h
    return SEA_LEVEL_PRESSURE * (temperature / SEA_LEVEL_TEMPERATURE) ** (
        GRAVITY / (LAPSE_RATE * GAS_CONSTANT))
