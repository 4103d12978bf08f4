"""The lateral controller: gain design, limits, fallback, the closed loop in the simulator.

- Design: on a decoupled model the gains are the hand-computed one-state roll and two-state
  (β, r) Dutch-roll ones; with servos, delay and washout the closed loop built by
  :func:`lateral_loop` has the target roll pole and Dutch-roll damping; the dimensional model is
  the simulator's own linearisation.
- Controller: fallback reasons, rate and magnitude limits, blend back.
- Closed loop: a rudder doublet scheduled on the truth derivatives flies the designed Dutch-roll
  damping, against the open loop's 0.41.
"""

from dataclasses import replace
import math
from pathlib import Path

import numpy as np
import pytest

from aero_sysid.control.lateral_control import (
    lateral_loop,
    LateralController,
    LateralGains,
    LateralModel,
    place_lateral,
    two_state_yaw_gain,
)
from aero_sysid.control.pitch_control import BLENDING, DesignError, FALLBACK, SCHEDULED
from aero_sysid.errors import ConfigError
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES, RpvAerodynamics
from aero_sysid.sim.aircraft import Aircraft
from aero_sysid.sim.trim import linearise, trim
from aero_sysid.studies.closed_loop import model_derivatives, truth_derivatives
from aero_sysid.studies.lateral_closed_loop import (
    dutch_roll_mode,
    fly_rudder_doublet,
    lateral_network,
    plot_rudder_doublet,
    TARGET,
)

REPO = Path(__file__).resolve().parents[2]
LATERAL_NOISY = REPO / 'bags' / 'lateral_noisy'
AIRSPEED, ALTITUDE = 23.0, 150.0
TAU, ZETA = TARGET.roll_time_constant, TARGET.dutch_roll_damping


@pytest.fixture(scope='module')
def at_trim(vehicle):
    """The trim point, its exact Jacobian (labelled), α and the density there."""
    aircraft = Aircraft(vehicle)
    point = trim(aircraft, AIRSPEED, ALTITUDE)
    _, loads = aircraft.evaluate(point.state, point.controls)
    jacobian = LabelledArray(aircraft.aero.jacobian(np.array(loads.inputs)), COEFFICIENT_NAMES,
                             INPUT_NAMES)
    return {'aircraft': aircraft, 'point': point, 'jacobian': jacobian,
            'alpha': float(loads.inputs[0]), 'density': float(vehicle.density(ALTITUDE))}


def _model(at_trim, vehicle, jacobian=None):
    return LateralModel.from_derivatives(
        at_trim['jacobian'] if jacobian is None else jacobian, airspeed=AIRSPEED,
        density=at_trim['density'], vehicle=vehicle, alpha=at_trim['alpha'])


def _damping(pole):
    return -pole.real / abs(pole)


# --- design --------------------------------------------------------------------------------


def test_decoupled_design_is_the_hand_computed_roll_and_dutch_roll(vehicle):
    """Without cross terms (Cl_β, Cl_r, Cn_p, Ixz, α₀ = 0) the modes separate exactly."""
    aero = RpvAerodynamics()
    flat = replace(vehicle, ixz=0.0)
    entries = {('CY', 'beta'): aero.cy_beta, ('CY', 'r_hat'): aero.cy_r,
               ('CY', 'rudder'): aero.cy_rudder, ('Cl', 'p_hat'): aero.cl_p,
               ('Cl', 'aileron'): aero.cl_aileron, ('Cn', 'beta'): aero.cn_beta,
               ('Cn', 'r_hat'): aero.cn_r, ('Cn', 'rudder'): aero.cn_rudder}
    rows, cols = ('CY', 'Cl', 'Cn'), ('beta', 'p_hat', 'r_hat', 'aileron', 'rudder')
    values = np.array([[entries.get((r, c), 0.0) for c in cols] for r in rows])
    rho = 1.2
    model = LateralModel.from_derivatives(LabelledArray(values, rows, cols), airspeed=AIRSPEED,
                                          density=rho, vehicle=flat)
    # By hand: Q_y = q̄S/(mV), b̂ = b/(2V); N = q̄Sb/Izz, L = q̄Sb/Ixx per unit coefficient.
    qs = 0.5 * rho * AIRSPEED ** 2 * vehicle.wing_area
    hat = vehicle.span / (2.0 * AIRSPEED)
    qy, qn, ql = (qs / (vehicle.mass * AIRSPEED), qs * vehicle.span / vehicle.izz,
                  qs * vehicle.span / vehicle.ixx)
    y_beta, y_r, y_rudder = qy * aero.cy_beta, qy * aero.cy_r * hat, qy * aero.cy_rudder
    n_beta, n_r, n_rudder = qn * aero.cn_beta, qn * aero.cn_r * hat, qn * aero.cn_rudder
    l_p, l_aileron = ql * aero.cl_p * hat, ql * aero.cl_aileron

    def dutch_roll(k_r):
        return np.linalg.eigvals(np.array([[y_beta, y_r - 1.0 + y_rudder * k_r],
                                           [n_beta, n_r + n_rudder * k_r]]))
    k_r = two_state_yaw_gain(model, ZETA)
    # Round-off of a quadratic's root: 1e-9.
    assert _damping(dutch_roll(k_r)[0]) == pytest.approx(ZETA, abs=1e-9)
    assert _damping(dutch_roll(0.0)[0]) < ZETA - 0.1          # the damper adds damping
    assert k_r > 0.0                                           # +rudder yaws nose left
    design = place_lateral(lateral_loop(model), model, TAU, ZETA)
    # Newton stops at 1e-9 on the targets; the Jacobian is by finite differences: 1e-6.
    assert design.gains.k_r == pytest.approx(k_r, rel=1e-6)
    assert design.gains.k_p == pytest.approx((-1.0 / TAU - l_p) / l_aileron, rel=1e-6)


def test_design_with_servos_delay_and_washout_has_the_target_modes(at_trim, vehicle):
    model = _model(at_trim, vehicle)
    loop = lateral_loop(model, TARGET.actuator, TARGET.yaw_washout)
    assert len(loop.states) == 4 + 2 * 3 + 1
    design = place_lateral(loop, model, TAU, ZETA)
    poles = np.linalg.eigvals(loop.closed_loop(design.gains))
    # Newton converges to 1e-9 on both targets; eigenvalue round-off is far smaller.
    assert np.min(np.abs(poles + 1.0 / TAU)) < 1e-6
    oscillatory = poles[(poles.imag > 0.0) & (np.abs(poles) < 10.0)]   # servos are > 25 rad/s
    assert oscillatory.size == 1
    assert _damping(oscillatory[0]) == pytest.approx(ZETA, abs=1e-8)
    assert design.modes.dutch_roll == pytest.approx(oscillatory[0], abs=1e-9)
    # Open loop: Dutch roll 0.41 (the target is clearly another), roll mode 33 ms.
    open_poles = np.linalg.eigvals(loop.a)
    open_dutch = open_poles[(open_poles.imag > 0.0) & (np.abs(open_poles) < 10.0)][0]
    assert _damping(open_dutch) == pytest.approx(0.407, abs=0.005)
    # Two-state start differs from the exact gain (the coupled roll and servo matter).
    assert abs(two_state_yaw_gain(model, ZETA) - design.gains.k_r) > 0.01


def test_lateral_model_matches_the_simulator_linearisation(at_trim, vehicle):
    """β = v/V: rows of β are the v rows over V, the β column the v column times V."""
    lin = linearise(at_trim['aircraft'], at_trim['point'])
    names = ['v', 'p', 'r', 'phi', 'aileron', 'rudder']
    block = lin.block(names)
    scale = np.array([AIRSPEED, 1.0, 1.0, 1.0])
    expected_a = block[:4, :4] / scale[:, None] * scale[None, :]
    expected_b = block[:4, 4:] / scale[:, None]
    model = _model(at_trim, vehicle)
    # Central differences of step 1e-5 in SI units, and the β ≈ v/V linearisation: 1e-4 of the
    # largest entry.
    np.testing.assert_allclose(model.a, expected_a, atol=1e-4 * np.abs(expected_a).max())
    np.testing.assert_allclose(np.column_stack([model.b_aileron, model.b_rudder]), expected_b,
                               atol=1e-4 * np.abs(expected_b).max())


def test_design_refuses_a_model_without_authority(at_trim, vehicle):
    jac = at_trim['jacobian']
    values = jac.values.copy()
    values[jac.rows.index('Cl'), jac.cols.index('aileron')] = 0.0
    model = _model(at_trim, vehicle, LabelledArray(values, jac.rows, jac.cols))
    with pytest.raises(DesignError, match='no aileron or rudder authority'):
        place_lateral(lateral_loop(model), model, TAU, ZETA)
    with pytest.raises(ValueError, match='dutch_roll_damping'):
        place_lateral(lateral_loop(model), model, TAU, 1.2)


def test_missing_derivatives_are_named(at_trim, vehicle):
    jac = at_trim['jacobian']
    keep = [c for c in jac.cols if c != 'rudder']
    values = jac.values[:, [jac.cols.index(c) for c in keep]]
    with pytest.raises(ValueError, match='derivatives lack Cn/rudder'):
        _model(at_trim, vehicle, LabelledArray(values, jac.rows, keep))


# --- controller ----------------------------------------------------------------------------


def _controller(vehicle, **changes):
    return LateralController(vehicle, replace(TARGET, **changes))


def _command(controller, at_trim, t, p=0.0, r=0.0):
    return controller.command(t, p, r, AIRSPEED, at_trim['density'], at_trim['alpha'])


def _designed(at_trim, vehicle):
    model = _model(at_trim, vehicle)
    return place_lateral(lateral_loop(model, TARGET.actuator, TARGET.yaw_washout), model, TAU,
                         ZETA).gains


def _with(jac, row, col, value):
    values = jac.values.copy()
    values[jac.rows.index(row), jac.cols.index(col)] = value
    return LabelledArray(values, jac.rows, jac.cols)


@pytest.mark.parametrize('case, reason', [
    ('none', 'no derivatives yet'),
    ('invalid', 'derivatives invalid: extrapolating'),
    ('stale', 'derivatives stale'),
    ('nan', 'derivatives invalid: non-finite derivatives'),
    ('uncertain', 'derivatives uncertain: Cn/beta'),
    ('missing', 'derivatives unusable: derivatives lack Cl/p_hat'),
    ('no authority', 'no design: no aileron or rudder authority'),
])
def test_fallback_reasons(at_trim, vehicle, case, reason):
    jac = at_trim['jacobian']
    controller = _controller(vehicle)
    if case == 'invalid':
        controller.update_derivatives(jac, 0.0, False, 'extrapolating')
    elif case == 'stale':
        controller.update_derivatives(jac, -1.0)
    elif case == 'nan':
        controller.update_derivatives(_with(jac, 'Cn', 'r_hat', math.nan), 0.0)
    elif case == 'uncertain':
        std = LabelledArray(np.zeros_like(jac.values), jac.rows, jac.cols)
        controller.update_derivatives(jac, 0.0, std=_with(std, 'Cn', 'beta', 0.06))
    elif case == 'missing':
        keep = [c for c in jac.cols if c != 'p_hat']
        controller.update_derivatives(
            LabelledArray(jac.values[:, [jac.cols.index(c) for c in keep]], jac.rows, keep), 0.0)
    elif case == 'no authority':
        controller.update_derivatives(_with(jac, 'Cl', 'aileron', 0.01), 0.0)
    out = _command(controller, at_trim, 0.0, p=0.1, r=0.1)
    assert controller.status.mode == FALLBACK
    assert controller.status.reason.startswith(reason)
    assert controller.status.gains == TARGET.fallback
    # The fallback damper acts on r - r_ref, which starts at r: nothing at the first command.
    assert out == {'aileron': 0.0, 'rudder': 0.0}


def test_gains_are_rate_limited_then_scheduled(at_trim, vehicle):
    designed = _designed(at_trim, vehicle)
    controller = _controller(vehicle, blend_time=0.0)
    dt, t = 0.02, 0.0
    previous = TARGET.fallback.as_array()
    while controller.status.mode != SCHEDULED:
        controller.update_derivatives(at_trim['jacobian'], t)
        _command(controller, at_trim, t)
        gains = controller.status.gains.as_array()
        # Each step moves by at most the rate limit × dt (plus float round-off).
        assert np.all(np.abs(gains - previous)
                      <= TARGET.gain_rate_limit.as_array() * (dt if t > 0.0 else 0.0) + 1e-15)
        previous, t = gains, t + dt
        assert t < 5.0
    # Same design as computed here, within the Newton tolerance.
    np.testing.assert_allclose(controller.status.gains.as_array(), designed.as_array(),
                               rtol=1e-6)
    # (k_r - fallback k_r) / rate limit: the rudder gain needed its time.
    assert t >= (designed.k_r - TARGET.fallback.k_r) / TARGET.gain_rate_limit.k_r


def test_blend_back_after_a_fault_is_gradual(at_trim, vehicle):
    controller = _controller(vehicle)
    jac = at_trim['jacobian']
    for k in range(200):                       # 4 s scheduled
        controller.update_derivatives(jac, 0.02 * k)
        _command(controller, at_trim, 0.02 * k)
    assert controller.status.mode == SCHEDULED
    controller.update_derivatives(jac, 4.0, False, 'out of envelope')
    _command(controller, at_trim, 4.0)
    assert controller.status.mode == FALLBACK
    controller.update_derivatives(jac, 4.02)
    _command(controller, at_trim, 4.02)
    assert controller.status.mode == BLENDING
    assert controller.status.blend == pytest.approx(0.02 / TARGET.blend_time, abs=1e-12)


def test_command_signs_washout_and_limits(at_trim, vehicle):
    controller = _controller(vehicle, blend_time=0.0, gain_rate_limit=LateralGains(1e3, 1e3),
                             gain_limit=LateralGains(0.3, 0.05))
    designed = _designed(at_trim, vehicle)
    assert designed.k_r > 0.05 > designed.k_p
    controller.update_derivatives(at_trim['jacobian'], 0.0)
    _command(controller, at_trim, 0.0)            # r_ref = 0
    out = _command(controller, at_trim, 0.02, p=0.1, r=0.1)
    assert controller.status.saturated            # k_r held at its 0.05 limit
    k_r = 0.05
    r_ref = -math.expm1(-0.02 / TARGET.yaw_washout) * 0.1
    # Both positive: +aileron rolls left against p > 0, +rudder yaws left against r > 0.
    assert out['aileron'] == pytest.approx(designed.k_p * 0.1, rel=1e-6)
    assert out['rudder'] == pytest.approx(k_r * (0.1 - r_ref), rel=1e-6)
    big = _command(controller, at_trim, 0.04, p=100.0, r=-100.0)
    assert big == {'aileron': TARGET.max_increment, 'rudder': -TARGET.max_increment}


@pytest.mark.parametrize('change, match', [
    ({'roll_time_constant': 0.0}, 'roll_time_constant must be > 0'),
    ({'dutch_roll_damping': 1.0}, 'dutch_roll_damping must be < 1'),
    ({'yaw_washout': math.nan}, 'yaw_washout must be a finite number'),
    ({'fallback': LateralGains(0.0, 0.9)}, r'fallback.k_r must be within ±gain_limit.k_r'),
])
def test_config_refuses_bad_values(change, match):
    with pytest.raises(ConfigError, match=match):
        replace(TARGET, **change)


# --- closed loop in the simulator -----------------------------------------------------------


@pytest.fixture(scope='module')
def open_loop(vehicle):
    return fly_rudder_doublet(vehicle, None, None)


@pytest.fixture(scope='module')
def truth_loop(vehicle):
    return fly_rudder_doublet(vehicle, truth_derivatives(vehicle))


def test_closed_loop_rudder_doublet_flies_the_designed_dutch_roll(open_loop, truth_loop,
                                                                  at_trim, vehicle):
    # The open loop's Dutch roll: the linear model's 0.407 (flight fit vs eigenvalues: 0.005).
    assert open_loop.damping == pytest.approx(0.407, abs=0.005)
    assert truth_loop.designed == ZETA
    print(f'\n[truth] designed ζ {ZETA:g}, flown {truth_loop.frequency:.3f} rad/s, '
          f'ζ {truth_loop.damping:.4f} (open loop {open_loop.frequency:.3f}, '
          f'{open_loop.damping:.4f})')
    # Exact derivatives: only the linearisation about trim, the Padé delay model and the fit's
    # missing r_ref state remain (measured 0.1 %): 2 %.
    assert truth_loop.damping == pytest.approx(ZETA, rel=0.02)
    model = _model(at_trim, vehicle)
    design = place_lateral(lateral_loop(model, TARGET.actuator, TARGET.yaw_washout), model,
                           TAU, ZETA)
    assert truth_loop.frequency == pytest.approx(design.modes.dutch_roll_frequency, rel=0.02)
    assert truth_loop.damping > open_loop.damping + 0.15


def test_dutch_roll_fit_needs_a_free_response(open_loop):
    with pytest.raises(ValueError, match=r'no oscillatory mode between 1 and 12 rad/s'):
        dutch_roll_mode(open_loop.record, 0.0, 1.0)        # trim only: nothing to fit


def test_plot_rudder_doublet_writes_a_png(open_loop, truth_loop, tmp_path):
    path = tmp_path / 'lateral.png'
    plot_rudder_doublet({'open loop': open_loop.record, 'truth': truth_loop.record}, path)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.skipif(not (LATERAL_NOISY / 'metadata.yaml').exists(),
                    reason='shipped bags not built (make bags)')
def test_closed_loop_on_the_network_trained_on_lateral_noisy(vehicle, open_loop):
    network = lateral_network(LATERAL_NOISY, vehicle)
    flown = fly_rudder_doublet(vehicle, model_derivatives(network, vehicle))
    print(f'\n[network] designed ζ {ZETA:g}, flown {flown.frequency:.3f} rad/s, '
          f'ζ {flown.damping:.4f}')
    # The network's Cn_β, Cn_r, Cn_δr errors on the noisy flight (a few %, the lateral study)
    # move the flown damping from the designed one (measured 0.2 %): 5 %.
    assert flown.damping == pytest.approx(ZETA, rel=0.05)
    assert flown.damping > open_loop.damping + 0.15
