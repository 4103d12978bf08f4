"""JSBSim as an outside flight dynamics model: loading, vehicle constants, trim, exact truth.

ROS-free. Only the development aircraft in :data:`DEVELOPMENT_AIRCRAFT` may be loaded; every
other JSBSim aircraft is held back to judge the identification and is refused here.

Conventions (verified by ``test/sim/test_jsbsim_flight.py``):

- JSBSim's body axes are aerospace FRD, like the package's inside; its aerodynamic forces
  ``forces/fb[xyz]-aero-lbs`` are body axes and ``moments/[lmn]-aero-lbsft`` are body axes about
  the centre of gravity (moment about the reference point plus r × F).
- JSBSim's inertia matrix (``FGMassBalance.get_J()``) is the one its equations of motion use;
  the contract's ``ixz`` (+∫xz dm, matrix element -Ixz) is ``-J[0, 2]``. The property
  ``inertia/ixz-slugs_ft2`` returns ``+J[0, 2]``, the opposite sign of the contract.
- Surfaces: package elevator = ``fcs/elevator-pos-rad`` (+ = nose down), rudder =
  ``fcs/rudder-pos-rad`` (+ = nose left), aileron = ``-fcs/left-aileron-pos-rad`` (+ = roll
  left; JSBSim's aileron is roll-right positive). Throttle = mean ``fcs/throttle-pos-norm``.

Truth derivatives (:class:`AeroEvaluator`): JSBSim's aerodynamics reads its inputs from tied,
read-only properties (``aero/alpha-rad``, ``velocities/p-aero-rad_sec``, ...), so they cannot be
perturbed in the flying model. A second JSBSim instance loads a copy of the aircraft whose
``<aerodynamics>`` block reads the rate, α̇, surface, gear, flap and propulsion properties from
free ``sysid/...`` nodes instead; it floats motionless (integration suspended) at the flight's
altitude, and α, β and airspeed are set exactly through the wind. Each evaluation runs the
suspended model twice so that JSBSim's one-frame-lagged ``aero/cl-squared`` settles on the
perturbed lift. Derivatives are central differences of that evaluation with every other input
held, including the propeller slipstream properties (engine states, not inputs): the throttle
derivative is therefore zero in every model flown, even where slipstream (J3Cub, DHC6) makes the
aerodynamics depend on thrust.
"""

from dataclasses import dataclass
import math
from pathlib import Path
import re
import shutil
import tempfile
from typing import Mapping, Optional, Sequence

import jsbsim
import numpy as np
import yaml

from aero_sysid.errors import ConfigError
from aero_sysid.sampling import kinematics
from aero_sysid.sampling.samples import ALL_COEFFICIENTS
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.aerodynamics import INPUT_NAMES

FT = 0.3048                       # m per ft
SLUG = 14.593902937206364         # kg per slug
LBF = 4.4482216152605             # N per lbf
PSF = LBF / FT ** 2               # Pa per lbf/ft²
SLUG_FT2 = SLUG * FT ** 2         # kg·m² per slug·ft²


@dataclass(frozen=True)
class FlightCondition:
    """Default trim and excitation scale of one aircraft: m/s true airspeed, m MSL, s."""

    airspeed: float
    altitude: float
    pulse: float


# The only JSBSim aircraft this package flies (the rest are held back for judging).
DEVELOPMENT_AIRCRAFT: Mapping[str, FlightCondition] = {
    'pa28': FlightCondition(45.0, 1000.0, 0.6),
    'c310': FlightCondition(60.0, 1000.0, 0.6),
    'J3Cub': FlightCondition(32.0, 1000.0, 0.6),
    '737': FlightCondition(130.0, 3000.0, 1.0),
    'T37': FlightCondition(100.0, 2000.0, 0.6),
    'A4': FlightCondition(150.0, 3000.0, 0.5),
    'DHC6': FlightCondition(60.0, 1000.0, 0.8),
}

SURFACE_POSITIONS = {'elevator': 'fcs/elevator-pos-rad', 'aileron': 'fcs/left-aileron-pos-rad',
                     'rudder': 'fcs/rudder-pos-rad'}
# Package surface = sign × JSBSim property of SURFACE_POSITIONS.
SURFACE_SIGNS = {'elevator': 1.0, 'aileron': -1.0, 'rudder': 1.0}
SURFACE_COMMANDS = {'elevator': 'fcs/elevator-cmd-norm', 'aileron': 'fcs/aileron-cmd-norm',
                    'rudder': 'fcs/rudder-cmd-norm'}
AERO_RATES = ('velocities/p-aero-rad_sec', 'velocities/q-aero-rad_sec',
              'velocities/r-aero-rad_sec')
BODY_RATES = ('velocities/p-rad_sec', 'velocities/q-rad_sec', 'velocities/r-rad_sec')
INERTIAL_RATES = ('velocities/pi-rad_sec', 'velocities/qi-rad_sec', 'velocities/ri-rad_sec')
AERO_FORCES = ('forces/fbx-aero-lbs', 'forces/fby-aero-lbs', 'forces/fbz-aero-lbs')
AERO_MOMENTS = ('moments/l-aero-lbsft', 'moments/m-aero-lbsft', 'moments/n-aero-lbsft')
PROP_FORCES = ('forces/fbx-prop-lbs', 'forces/fby-prop-lbs', 'forces/fbz-prop-lbs')
PROP_MOMENTS = ('moments/l-prop-lbsft', 'moments/m-prop-lbsft', 'moments/n-prop-lbsft')
TOTAL_FORCES = ('forces/fbx-total-lbs', 'forces/fby-total-lbs', 'forces/fbz-total-lbs')
AERO_VELOCITY = ('velocities/u-aero-fps', 'velocities/v-aero-fps', 'velocities/w-aero-fps')
GROUND_VELOCITY = ('velocities/u-fps', 'velocities/v-fps', 'velocities/w-fps')
EULER = ('attitude/phi-rad', 'attitude/theta-rad', 'attitude/psi-rad')
WIND_NED = ('atmosphere/wind-north-fps', 'atmosphere/wind-east-fps', 'atmosphere/wind-down-fps')

# Aerodynamic-block properties the evaluator reads from free nodes (held or perturbed).
_HELD_PREFIXES = ('fcs/', 'gear/', 'propulsion/', 'systems/', 'velocities/p', 'velocities/q',
                  'velocities/r', 'aero/alphadot', 'aero/betadot', 'aero/h_b-', 'aero/hoverb')
_FREE_ROOT = 'sysid'
# Held properties that are functions of a perturbed input, and how they follow it.
_SURFACE_FORMS = {'fcs/elevator-pos-rad': ('elevator', 'rad'),
                  'fcs/elevator-pos-deg': ('elevator', 'deg'),
                  'fcs/mag-elevator-pos-rad': ('elevator', 'mag'),
                  'fcs/left-aileron-pos-rad': ('aileron', 'rad'),
                  'fcs/left-aileron-pos-deg': ('aileron', 'deg'),
                  'fcs/rudder-pos-rad': ('rudder', 'rad'),
                  'fcs/rudder-pos-deg': ('rudder', 'deg'),
                  'fcs/mag-rudder-pos-rad': ('rudder', 'mag')}
_RATE_FORMS = {name: i for i, name in enumerate(AERO_RATES)}
_RATE_FORMS.update({name: i for i, name in enumerate(BODY_RATES)})
_ALPHA_DOT_FORMS = ('aero/alphadot-rad_sec', 'aero/alphadot-deg_sec')
_CONTROL_PROPERTY = re.compile(r'fcs/.*(elevator|aileron|rudder|throttle)')
# Central-difference steps per input (rad, non-dimensional, m/s, throttle fraction).
STEPS = {'alpha': 1e-4, 'beta': 1e-4, 'q_hat': 1e-5, 'p_hat': 1e-5, 'r_hat': 1e-5,
         'alpha_dot_hat': 1e-5, 'airspeed': 1e-2, 'elevator': 1e-4, 'aileron': 1e-4,
         'rudder': 1e-4, 'throttle': 1e-3}
_INDEX = {name: i for i, name in enumerate(INPUT_NAMES)}


# JSBSim integrator of the body rates: 3 = Adams-Bashforth 2. JSBSim's default (1, rectangular
# Euler) moves the rates over a step with the moment at the step's start, so the recorded loads
# led the gyro's motion by half a step (2.5 ms at 200 Hz): A4 Cn_r̂ fitted to the calm flight's
# measured labels read 0.72 of the truth, 0.96 with Adams-Bashforth 2.
ROTATIONAL_RATE_INTEGRATOR = 3


def root_dir() -> Path:
    """The aircraft/engine/systems data shipped inside the ``jsbsim`` wheel."""
    return Path(jsbsim.get_default_root_dir())


def check_aircraft(name: str) -> None:
    """Raise ConfigError unless ``name`` is a development aircraft (the rest are held back)."""
    if name not in DEVELOPMENT_AIRCRAFT:
        raise ConfigError(f'JSBSim aircraft {name!r} is not a development aircraft (choose from '
                          f'{", ".join(DEVELOPMENT_AIRCRAFT)}); the others are held back')


def _exec(dt: float) -> jsbsim.FGFDMExec:
    fdm = jsbsim.FGFDMExec(str(root_dir()))
    fdm.set_debug_level(0)
    fdm.set_dt(dt)
    return fdm


def _load(name: str, dt: float, held: Sequence[str] = ()) -> jsbsim.FGFDMExec:
    """Load a staged copy of ``name``: no socket or file I/O, ``held`` read from free nodes.

    JSBSim reads every file at load time, so the copy is removed once the model is loaded.
    """
    check_aircraft(name)
    fdm = _exec(dt)
    with tempfile.TemporaryDirectory(prefix='aero_sysid_jsbsim_') as tmp:
        target = Path(tmp) / 'aircraft' / name
        shutil.copytree(root_dir() / 'aircraft' / name, target)
        xml_path = target / f'{name}.xml'
        xml_path.write_text(_redirect(_without_io(xml_path.read_text()), held))
        for n in held:
            fdm.get_property_manager().get_node(f'{_FREE_ROOT}/{n}', True)
        fdm.set_aircraft_path(str(Path(tmp) / 'aircraft'))
        if not fdm.load_model(name):
            raise ConfigError(f'JSBSim could not load aircraft {name!r}')
    fdm['propulsion/fuel_freeze'] = 1.0
    return fdm


def _without_io(xml: str) -> str:
    """``xml`` without its input sockets and output (socket/file) directives."""
    xml = re.sub(r'<input\s+port[^>]*?(/>|>.*?</input>)', '', xml, flags=re.S)
    return re.sub(r'<output\s+name[^>]*?(/>|>.*?</output>)', '', xml, flags=re.S)


def aero_block(name: str) -> str:
    """The ``<aerodynamics>`` block of development aircraft ``name``'s configuration file."""
    check_aircraft(name)
    xml = (root_dir() / 'aircraft' / name / f'{name}.xml').read_text()
    block = re.search(r'<aerodynamics.*?</aerodynamics>', xml, re.S)
    if block is None:
        raise ConfigError(f'{name}: the aircraft file has no <aerodynamics> block')
    return block.group(0)


def load_aircraft(name: str, dt: float = 1.0 / 200.0) -> jsbsim.FGFDMExec:
    """A JSBSim executive with development aircraft ``name`` loaded, fuel frozen, step dt (s).

    Loaded from the wheel's data without the configuration's input/output sockets and log
    files. Fuel is frozen so that mass, centre of gravity and inertia stay the vehicle constants.
    The body rates are integrated by Adams-Bashforth 2 (:data:`ROTATIONAL_RATE_INTEGRATOR`).
    """
    fdm = _load(name, dt)
    fdm['simulation/integrator/rate/rotational'] = ROTATIONAL_RATE_INTEGRATOR
    return fdm


def vector(fdm: jsbsim.FGFDMExec, names: Sequence[str]) -> np.ndarray:
    """The values of ``names`` (JSBSim units) as an array."""
    return np.array([fdm[n] for n in names])


def vehicle_constants(fdm: jsbsim.FGFDMExec, air_density: float = 0.0) -> Vehicle:
    """Mass, inertia (aerospace body axes, ixz = +∫xz dm) and S, c̄, b of the loaded model (SI).

    Ixy and Iyz (ignored by the package) are not returned; :func:`cross_products` gives them.
    """
    j = np.asarray(fdm.get_mass_balance().get_J()) * SLUG_FT2
    return Vehicle(mass=fdm['inertia/mass-slugs'] * SLUG, ixx=float(j[0, 0]),
                   iyy=float(j[1, 1]), izz=float(j[2, 2]), ixz=float(-j[0, 2]),
                   wing_area=fdm['metrics/Sw-sqft'] * FT ** 2, chord=fdm['metrics/cbarw-ft'] * FT,
                   span=fdm['metrics/bw-ft'] * FT, air_density=air_density)


def cross_products(fdm: jsbsim.FGFDMExec) -> tuple[float, float]:
    """(Ixy, Iyz) = (+∫xy dm, +∫yz dm) in kg·m² (body axes), which the package assumes are 0."""
    j = np.asarray(fdm.get_mass_balance().get_J()) * SLUG_FT2
    return float(-j[0, 1]), float(-j[1, 2])


def write_vehicle_yaml(vehicle: Vehicle, path: 'str | Path', aircraft: str) -> Path:
    """Write ``vehicle`` as a ROS 2 parameter file like ``config/rpv.yaml``; returns the path."""
    document = {'/**': {'ros__parameters': {'vehicle': vehicle.to_parameters()}}}
    text = (f'# JSBSim {aircraft} (jsbsim {jsbsim.__version__}), SI units, aerospace body '
            'axes (ixz = +∫xz dm).\n' + yaml.safe_dump(document, sort_keys=False))
    out = Path(path)
    out.write_text(text)
    return out


def _has(fdm: jsbsim.FGFDMExec, name: str) -> bool:
    return bool(fdm.get_property_manager().hasNode(name))


def engine_count(fdm: jsbsim.FGFDMExec) -> int:
    """Number of engines of the loaded model."""
    return int(fdm.get_propulsion().get_num_engines())


def throttle_position(fdm: jsbsim.FGFDMExec) -> float:
    """Mean throttle position over the engines, [0, 1]."""
    n = engine_count(fdm)
    return float(np.mean([fdm[f'fcs/throttle-pos-norm[{i}]'] for i in range(n)])) if n else 0.0


def set_throttle(fdm: jsbsim.FGFDMExec, value: float) -> None:
    """Command every engine's throttle to ``value`` (clipped to [0, 1])."""
    for i in range(engine_count(fdm)):
        fdm[f'fcs/throttle-cmd-norm[{i}]'] = min(max(value, 0.0), 1.0)


@dataclass(frozen=True)
class TrimPoint:
    """A JSBSim trim: the normalised commands it found and the flight condition (SI)."""

    commands: dict[str, float]   # JSBSim command property → value
    throttle: float              # throttle command, [0, 1]
    airspeed: float              # m/s
    altitude: float              # m above mean sea level
    alpha: float                 # rad
    theta: float                 # rad


def _start_engines(fdm: jsbsim.FGFDMExec, throttle: float) -> None:
    """Mixture rich, magnetos on, propellers fine pitch, every engine running."""
    for i in range(engine_count(fdm)):
        for prop, value in ((f'fcs/mixture-cmd-norm[{i}]', 1.0),
                            (f'fcs/advance-cmd-norm[{i}]', 0.0)):
            if _has(fdm, prop):
                fdm[prop] = value
    set_throttle(fdm, throttle)
    fdm['propulsion/magneto_cmd'] = 3.0
    fdm['propulsion/set-running'] = -1.0


def trim(fdm: jsbsim.FGFDMExec, airspeed: float, altitude: float, *, heading: float = 0.0,
         latitude: float = 45.0, longitude: float = 5.0, settle: float = 2.0) -> TrimPoint:
    """Trim wings-level, straight and level flight at ``airspeed`` m/s TAS and ``altitude`` m MSL.

    Gear up, flaps up, engines running (a piston engine that does not run after the trim is
    cranked with the starter and the trim retried once). Uses JSBSim's full trim
    (``simulation/do_simple_trim`` = 1). ``settle`` s of flight follow, then the trim is
    checked: raises ConfigError when JSBSim cannot trim or the trimmed flight does not hold.
    """
    fdm['ic/h-sl-ft'] = altitude / FT
    fdm['ic/vt-fps'] = airspeed / FT
    fdm['ic/gamma-deg'] = 0.0
    fdm['ic/psi-true-deg'] = heading
    fdm['ic/lat-geod-deg'] = latitude
    fdm['ic/long-gc-deg'] = longitude
    _start_engines(fdm, 0.6)
    fdm.run_ic()
    for prop in ('gear/gear-cmd-norm', 'fcs/flap-cmd-norm', 'fcs/speedbrake-cmd-norm',
                 'fcs/spoiler-cmd-norm'):
        if _has(fdm, prop):
            fdm[prop] = 0.0
    error = ''
    for attempt in range(2):
        if attempt:   # crank stopped engines, then retrim
            fdm['propulsion/starter_cmd'] = 1.0
            _run(fdm, 3.0)
            fdm['propulsion/starter_cmd'] = 0.0
        try:
            fdm['simulation/do_simple_trim'] = 1
            error = ''
        except jsbsim.TrimFailureError as exc:
            error = f'JSBSim trim failed ({exc})'
            continue
        if all(fdm[f'propulsion/engine[{i}]/set-running'] for i in range(engine_count(fdm))):
            break
        error = 'engines not running after trim'
    if error:
        raise ConfigError(f'{fdm.get_model_name()} at {airspeed:g} m/s, {altitude:g} m: {error}')
    point = TrimPoint({c: fdm[c] for c in _trim_commands(fdm)},
                      float(fdm['fcs/throttle-cmd-norm[0]']), fdm['velocities/vt-fps'] * FT,
                      fdm['position/h-sl-meters'], fdm['aero/alpha-rad'],
                      fdm['attitude/theta-rad'])
    _run(fdm, settle)
    drift = {'airspeed (m/s)': fdm['velocities/vt-fps'] * FT - point.airspeed,
             'altitude (m)': fdm['position/h-sl-meters'] - point.altitude,
             'pitch (deg)': math.degrees(fdm['attitude/theta-rad'] - point.theta),
             'roll (deg)': math.degrees(fdm['attitude/phi-rad'])}
    limits = {'airspeed (m/s)': 1.0, 'altitude (m)': 5.0, 'pitch (deg)': 1.0, 'roll (deg)': 2.0}
    bad = [f'{k} drifted {v:+.2f}' for k, v in drift.items() if abs(v) > limits[k] * settle / 2]
    if bad:
        raise ConfigError(f'{fdm.get_model_name()}: trim does not hold ({", ".join(bad)})')
    return point


def _trim_commands(fdm: jsbsim.FGFDMExec) -> list[str]:
    names = list(SURFACE_COMMANDS.values())
    names += [n for n in ('fcs/pitch-trim-cmd-norm', 'fcs/roll-trim-cmd-norm',
                          'fcs/yaw-trim-cmd-norm') if _has(fdm, n)]
    return names


def _run(fdm: jsbsim.FGFDMExec, seconds: float) -> None:
    for _ in range(int(round(seconds / fdm.get_delta_t()))):
        fdm.run()


def surfaces(fdm: jsbsim.FGFDMExec) -> np.ndarray:
    """Elevator, aileron, rudder (rad, package signs) as JSBSim reports them now."""
    return np.array([SURFACE_SIGNS[s] * fdm[p] for s, p in SURFACE_POSITIONS.items()])


def truth_inputs(fdm: jsbsim.FGFDMExec, vehicle: Vehicle) -> np.ndarray:
    """The 11 model inputs (:data:`INPUT_NAMES`) JSBSim's aerodynamics used this frame.

    Rates are JSBSim's air-relative body rates (``velocities/[pqr]-aero-rad_sec``);
    α̇ is ``aero/alphadot-rad_sec``; V is ``velocities/vt-fps``.
    """
    speed = fdm['velocities/vt-fps'] * FT
    half_chord, half_span = vehicle.chord / (2.0 * speed), vehicle.span / (2.0 * speed)
    p, q, r = vector(fdm, AERO_RATES)
    return np.array([fdm['aero/alpha-rad'], fdm['aero/beta-rad'], q * half_chord,
                     p * half_span, r * half_span, fdm['aero/alphadot-rad_sec'] * half_chord,
                     speed, *surfaces(fdm), throttle_position(fdm)])


def truth_coefficients(fdm: jsbsim.FGFDMExec, vehicle: Vehicle) -> np.ndarray:
    """CL, CD, Cm, CY, Cl, Cn (:data:`ALL_COEFFICIENTS`) of JSBSim's aerodynamic loads now.

    Body force and moment about the CG, non-dimensionalised with JSBSim's q̄ and the
    package's definitions (:func:`aero_sysid.sampling.kinematics.coefficients`).
    """
    return _coefficients(vehicle, vector(fdm, AERO_FORCES) * LBF,
                         vector(fdm, AERO_MOMENTS) * LBF * FT, fdm['aero/alpha-rad'],
                         fdm['aero/qbar-psf'] * PSF)


def _coefficients(vehicle: Vehicle, force: np.ndarray, moment: np.ndarray, alpha: float,
                  qbar: float) -> np.ndarray:
    return kinematics.coefficients(ALL_COEFFICIENTS, vehicle, force=force[None],
                                   moment=moment[None], alpha=np.array([alpha]),
                                   dynamic_pressure=np.array([qbar]))[0]


class AeroEvaluator:
    """JSBSim's own aerodynamics of one aircraft, evaluated at chosen inputs (see module doc).

    ``held`` names the properties (JSBSim names) that the aerodynamics reads but that are not
    set through α, β, V and altitude; :meth:`coefficients` and :meth:`jacobian` take their flight
    values from a :meth:`held_values` snapshot of the flying model.
    """

    def __init__(self, name: str, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        used = set(re.findall(r'<(?:property|independentVar)[^>]*>\s*-?([^<\s]+)\s*<',
                              aero_block(name)))
        self.held = tuple(sorted(n for n in used if n.startswith(_HELD_PREFIXES)))
        unknown = [n for n in self.held if _unmovable(n)]
        if unknown:
            raise ConfigError(f'{name}: aerodynamics reads {", ".join(unknown)}, which this '
                              'evaluator cannot move with the model inputs')
        fdm = _load(name, 1.0 / 120.0, self.held)
        fdm['ic/h-sl-ft'] = 3000.0
        fdm['ic/vt-fps'] = 0.0
        for angle in ('ic/phi-deg', 'ic/theta-deg', 'ic/psi-true-deg'):
            fdm[angle] = 0.0
        fdm.run_ic()
        fdm.suspend_integration()
        self.fdm = fdm

    def held_values(self, flying: jsbsim.FGFDMExec) -> dict[str, float]:
        """Snapshot of the held properties in the flying model ``flying``."""
        return {n: flying[n] for n in self.held}

    def command_gains(self, commands: Mapping[str, float]) -> dict[str, float]:
        """d(package surface, rad)/d(JSBSim command) per surface at the given trim commands.

        Measured on the evaluator's intact flight control system (its outputs are not read by
        its aerodynamics), so the flying model is not disturbed.
        """
        fdm = self.fdm
        for prop, value in commands.items():
            fdm[prop] = value
        gains = {}
        for surface, command in SURFACE_COMMANDS.items():
            base = commands.get(command, 0.0)
            ends = []
            for delta in (0.01, -0.01):
                fdm[command] = base + delta
                fdm.run()
                ends.append(SURFACE_SIGNS[surface] * fdm[SURFACE_POSITIONS[surface]])
            fdm[command] = base
            gains[surface] = (ends[0] - ends[1]) / 0.02
        fdm.run()
        return gains

    def _set_air(self, inputs: np.ndarray, altitude_ft: float) -> None:
        """Altitude, then the wind that gives the air-relative velocity of α, β, V."""
        fdm = self.fdm
        if fdm['position/h-sl-ft'] != altitude_ft:
            fdm['position/h-sl-ft'] = altitude_ft
            fdm.run()
        alpha, beta, speed = inputs[_INDEX['alpha']], inputs[_INDEX['beta']], inputs[
            _INDEX['airspeed']] / FT
        air = speed * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta),
                                math.sin(alpha) * math.cos(beta)])
        tl2b = np.asarray(fdm.get_propagate().get_Tl2b())
        wind = tl2b.T @ (vector(fdm, GROUND_VELOCITY) - air)
        for prop, value in zip(WIND_NED, wind.tolist()):
            fdm[prop] = value

    def _set_held(self, inputs: np.ndarray, held: Mapping[str, float],
                  offsets: Mapping[int, float]) -> None:
        veh, fdm = self.vehicle, self.fdm
        speed = inputs[_INDEX['airspeed']]
        rates = [inputs[_INDEX['p_hat']] * 2.0 * speed / veh.span,
                 inputs[_INDEX['q_hat']] * 2.0 * speed / veh.chord,
                 inputs[_INDEX['r_hat']] * 2.0 * speed / veh.span]
        for name in self.held:
            value = held[name]
            if name in _SURFACE_FORMS:
                surface, form = _SURFACE_FORMS[name]
                rad = SURFACE_SIGNS[surface] * inputs[_INDEX[surface]]
                value = {'rad': rad, 'deg': math.degrees(rad), 'mag': abs(rad)}[form]
            elif name in _RATE_FORMS:
                axis = _RATE_FORMS[name]
                value = rates[axis] + offsets.get(axis, 0.0) * (name in BODY_RATES)
            elif name == 'aero/alphadot-rad_sec':
                value = inputs[_INDEX['alpha_dot_hat']] * 2.0 * speed / veh.chord
            elif name == 'aero/alphadot-deg_sec':
                value = math.degrees(inputs[_INDEX['alpha_dot_hat']] * 2.0 * speed / veh.chord)
            fdm[f'{_FREE_ROOT}/{name}'] = value

    def coefficients(self, inputs: np.ndarray, held: Mapping[str, float],
                     altitude: float) -> np.ndarray:
        """CL, CD, Cm, CY, Cl, Cn of JSBSim's aerodynamics at ``inputs`` (11,) and altitude m.

        ``held`` is a :func:`flight_snapshot`: the held properties plus
        ``'sysid:rate_offset_<i>'`` (body minus air-relative rate, rad/s, i = p, q, r).
        """
        self._set_air(inputs, altitude / FT)
        offsets = {i: held[f'sysid:rate_offset_{i}'] for i in range(3)}
        self._set_held(inputs, held, offsets)
        fdm = self.fdm
        fdm.run()
        fdm.run()   # aero/cl-squared is the previous frame's lift: let it settle
        return _coefficients(self.vehicle, vector(fdm, AERO_FORCES) * LBF,
                             vector(fdm, AERO_MOMENTS) * LBF * FT, inputs[_INDEX['alpha']],
                             fdm['aero/qbar-psf'] * PSF)

    def air_state(self) -> np.ndarray:
        """α, β (rad), V (m/s) and q̄ (Pa) the evaluator's JSBSim computed last."""
        fdm = self.fdm
        return np.array([fdm['aero/alpha-rad'], fdm['aero/beta-rad'],
                         fdm['velocities/vt-fps'] * FT, fdm['aero/qbar-psf'] * PSF])

    def jacobian(self, inputs: np.ndarray, held: Mapping[str, float],
                 altitude: float) -> np.ndarray:
        """∂(6 coefficients)/∂(11 inputs) (6, 11) by central differences (:data:`STEPS`)."""
        out = np.empty((len(ALL_COEFFICIENTS), len(INPUT_NAMES)))
        for j, name in enumerate(INPUT_NAMES):
            step = STEPS[name]
            plus, minus = inputs.copy(), inputs.copy()
            plus[j] += step
            minus[j] -= step
            out[:, j] = (self.coefficients(plus, held, altitude)
                         - self.coefficients(minus, held, altitude)) / (2.0 * step)
        return out


def flight_snapshot(evaluator: AeroEvaluator, fdm: jsbsim.FGFDMExec) -> dict[str, float]:
    """Everything :meth:`AeroEvaluator.coefficients` holds, read from the flying model now."""
    held = evaluator.held_values(fdm)
    offsets = vector(fdm, BODY_RATES) - vector(fdm, AERO_RATES)
    held.update({f'sysid:rate_offset_{i}': float(v) for i, v in enumerate(offsets)})
    return held


def _unmovable(name: str) -> bool:
    """Whether held property ``name`` depends on a model input in a way not handled here."""
    if _CONTROL_PROPERTY.match(name):
        return name not in _SURFACE_FORMS
    if name.startswith('velocities/'):
        return name not in _RATE_FORMS
    if name.startswith('aero/alphadot'):
        return name not in _ALPHA_DOT_FORMS
    return False


def _redirect(xml: str, held: Sequence[str]) -> str:
    """``xml`` with the aerodynamics block reading each held property from ``sysid/<name>``."""
    block = re.search(r'<aerodynamics.*?</aerodynamics>', xml, re.S)
    names = set(held)
    if block is None or not names:
        return xml

    def swap(match: 're.Match[str]') -> str:
        name = match.group(3)
        if name not in names:
            return match.group(0)
        return f'{match.group(1)}{match.group(2)}{_FREE_ROOT}/{name}{match.group(4)}'
    body = re.sub(r'(<(?:property|independentVar)[^>]*>\s*)(-?)([^<\s]+)(\s*<)', swap,
                  block.group(0))
    return xml[:block.start()] + body + xml[block.end():]


def evaluator_residual(evaluator: AeroEvaluator, fdm: jsbsim.FGFDMExec,
                       vehicle: Optional[Vehicle] = None) -> np.ndarray:
    """Evaluator coefficients at the flight's inputs minus the flight's (6,): the self-check.

    Differs from zero only by JSBSim's one-frame lag of ``aero/cl-squared`` (drag).
    """
    veh = vehicle or evaluator.vehicle
    held = flight_snapshot(evaluator, fdm)
    return (evaluator.coefficients(truth_inputs(fdm, veh), held, fdm['position/h-sl-meters'])
            - truth_coefficients(fdm, veh))
