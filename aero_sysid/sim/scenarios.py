"""The shipped flights, by name: what ``aero-sysid make-bags`` writes into ``bags/``.

Two flights in the paper's mould (section 4.2), both at the 23 m/s, 150 m trim: ``baseline``
(about 50 s of varied manoeuvres exciting alpha, q_hat, airspeed, elevator and throttle at
several levels; the training flight) and ``validation`` (about 23 s of different manoeuvres).
Each comes noise-free (``_clean``), with realistic sensor noise (``_noisy``), and with noise,
moderate Dryden turbulence and a 3.6 m/s steady north-westerly (``_turbulent``). ``stall_noisy``
is a slow stall approach beyond CL_max and the recovery, with realistic noise.

The lateral-directional flights (``lateral_*``, about 30 s, and ``lateral_validation_*``, about
21 s, the same three variants) fly aileron and rudder cards (doublets, 3-2-1-1s, an
aileron/rudder multisine, steady sideslips, a bank-to-bank roll) with the
:class:`~aero_sysid.sim.pilot.EnvelopePilot` holding pitch attitude, airspeed and the bank limit.
"""

from dataclasses import dataclass

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.flight import FlightRecord, simulate
from aero_sysid.sim.pilot import EnvelopePilot

_BASELINE = (
    'trim:duration=2',
    'doublet:amplitude=0.026,pulse=0.4,settle=2.5',
    '3211:amplitude=0.05,unit=0.3,settle=3',
    'throttle_steps:amplitude=0.3,levels=1+-0.8+0,dwell=4',
    'multisine:axes=elevator+throttle,amplitude=0.05+0.15,duration=10,f_min=0.2,f_max=2',
    'doublet:amplitude=-0.09,pulse=0.5,settle=3',
    'sweep:amplitude=0.035,duration=8,f_start=0.3,f_end=2.5',
    '3211:amplitude=-0.07,unit=0.25,settle=2.5',
)
_VALIDATION = (
    'trim:duration=1.5',
    '3211:amplitude=-0.045,unit=0.35,settle=2',
    'multisine:axes=elevator+throttle,amplitude=0.04+0.2,duration=6,f_min=0.3,f_max=2.5',
    'doublet:axis=throttle,amplitude=0.25,pulse=1.2,settle=1.5',
    'sweep:amplitude=0.06,duration=4,f_start=0.25,f_end=1.5',
    'doublet:amplitude=0.07,pulse=0.3,settle=1.5',
)
_LATERAL = (
    'trim:duration=1',
    'doublet:axis=rudder,amplitude=0.07,pulse=0.6,settle=2',
    '3211:axis=aileron,amplitude=0.05,unit=0.3,settle=1.5',
    'multisine:axes=aileron+rudder,amplitude=0.06+0.07,duration=6,f_min=0.3,f_max=2',
    'sideslip:amplitude=0.07,ramp=0.8,hold=1.5,settle=1',
    'bank_to_bank:amplitude=0.06,roll=1.5,hold=0.5,settle=1',
)
_LATERAL_VALIDATION = (
    'trim:duration=1',
    '3211:axis=rudder,amplitude=-0.06,unit=0.3,settle=1.5',
    'multisine:axes=aileron+rudder,amplitude=0.05+0.06,duration=6,f_min=0.25,f_max=2.5',
    'doublet:axis=aileron,amplitude=-0.06,pulse=0.5,settle=2',
    'sideslip:amplitude=-0.05,ramp=0.8,hold=1.2,settle=1',
)
_STALL = ('trim:duration=1.5', 'stall:approach=11', 'trim:duration=1.5')
_WIND = (-2.0, 3.0, 0.0)     # NED m/s: 3.6 m/s from the north-west


@dataclass(frozen=True)
class Scenario:
    """One shipped flight: its bag name, a one-line description and how to fly it."""

    name: str
    description: str
    manoeuvres: tuple[str, ...]
    noise: str
    turbulence: str
    seed: int
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    airspeed: float = 23.0
    altitude: float = 150.0
    pilot: bool = False     # fly with the EnvelopePilot (a fresh one per flight)

    def fly(self, vehicle: Vehicle) -> FlightRecord:
        """Simulate this flight for ``vehicle``."""
        return simulate(vehicle, self.manoeuvres, airspeed=self.airspeed, altitude=self.altitude,
                        noise=self.noise, turbulence=self.turbulence, wind=self.wind,
                        seed=self.seed, controller=EnvelopePilot() if self.pilot else None)


def _variants(name: str, what: str, manoeuvres: tuple[str, ...], seed: int,
              pilot: bool = False) -> list[Scenario]:
    return [
        Scenario(f'{name}_clean', f'{what}; noise-free sensors, calm air', manoeuvres, 'none',
                 'none', seed, pilot=pilot),
        Scenario(f'{name}_noisy', f'{what}; realistic sensor noise, calm air', manoeuvres,
                 'realistic', 'none', seed, pilot=pilot),
        Scenario(f'{name}_turbulent', f'{what}; realistic sensor noise, moderate Dryden '
                 'turbulence and a 3.6 m/s north-westerly wind', manoeuvres, 'realistic',
                 'moderate', seed, _WIND, pilot=pilot),
    ]


SCENARIOS: dict[str, Scenario] = {s.name: s for s in [
    *_variants('baseline', 'Baseline flight: doublets, 3-2-1-1s, throttle steps, '
               'elevator/throttle multisine and an elevator sweep at several amplitudes',
               _BASELINE, 1),
    *_variants('validation', 'Validation flight: a different 3-2-1-1, multisine, '
               'throttle doublet, sweep and doublet', _VALIDATION, 2),
    Scenario('stall_noisy', 'Stall flight: slow power-off pull to alpha 18 deg, beyond CL_max, '
             'and a power-on recovery; realistic sensor noise, calm air', _STALL,
             'realistic', 'none', 3),
    *_variants('lateral', 'Lateral-directional flight: rudder doublet, aileron 3-2-1-1, '
               'aileron/rudder multisine, steady sideslips and a bank-to-bank roll, pitch and '
               'speed held by the pilot', _LATERAL, 4, pilot=True),
    *_variants('lateral_validation', 'Lateral-directional validation flight: a rudder '
               '3-2-1-1, a different multisine, an aileron doublet and sideslips, pitch and '
               'speed held by the pilot', _LATERAL_VALIDATION, 5, pilot=True),
]}


def scenario(name: str) -> Scenario:
    """The shipped flight called ``name``; raises ConfigError naming the known ones."""
    if name not in SCENARIOS:
        raise ConfigError(f'no shipped flight {name!r} (known: {", ".join(SCENARIOS)})')
    return SCENARIOS[name]
