"""Rotational-gust inputs: the air mass's pitch and yaw rates from the measured wind.

The lags are checked against their closed form, the sampler's inputs against an independent
integration of the MIL-F-8785C lag equations on an analytic wind, and the topic they need is
named when it is missing. Their use on JSBSim's turbulence is in test/studies/test_outside_fdm.py.
"""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from aero_sysid.errors import BagError, ConfigError
from aero_sysid.estimation.replay import replay_bag
from aero_sysid.identification.checkpoint import save_model
from aero_sysid.messages.bagio import BagWriter
from aero_sysid.messages.frames import frd_to_flu
from aero_sysid.sampling.gusts import GustRateFilter, PITCH_LAG, SETTLE_LAGS, wind_rates, YAW_LAG
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag, SamplerConfig

from flight_messages import AnalyticFlight, NS, odom, TEST_VEHICLE
from model_factories import fitted_model

SPAN = 10.0


def _wind(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 3) body FRD wind with no u component."""
    return np.column_stack([np.zeros_like(v), v, w])


def test_the_lags_follow_a_wind_ramp_in_closed_form():
    speed = 50.0
    stamps = np.arange(0, 400) * 10_000_000                    # 100 Hz, 4 s
    t = stamps / NS
    start = t[99]
    ramp = np.maximum(t - start, 0.0)                            # v̇_g = 2, ẇ_g = 3 from t[99]
    out = GustRateFilter(SPAN, max_gap=0.1).filter(
        stamps, np.full(len(stamps), speed), _wind(2.0 * ramp, 3.0 * ramp), np.zeros((400, 3)))
    after = t[100:] - start
    tau_q, tau_r = PITCH_LAG * SPAN / speed, YAW_LAG * SPAN / speed
    # A straight-line wind has its exact rate in each step's difference quotient, and a rate
    # held over the step is integrated exactly: the closed form holds to rounding (1e-12 of
    # the 0.06 rad/s step).
    np.testing.assert_allclose(out[100:, 0], -3.0 / speed * (1 - np.exp(-after / tau_q)),
                               atol=1e-12)
    np.testing.assert_allclose(out[100:, 1], 2.0 / speed * (1 - np.exp(-after / tau_r)),
                               atol=1e-12)
    # The lags start from zero at the first step and give nothing for SETTLE_LAGS pitch lags
    # (0.76 s here): the samples up to t = 0.77 s are NaN, the still air after them zero.
    settled = t - t[0] >= SETTLE_LAGS * tau_q + 1e-9
    assert np.all(np.isnan(out[~settled])) and np.all(np.isfinite(out[settled]))
    assert np.count_nonzero(~settled) == 77
    np.testing.assert_array_equal(out[settled & (t <= start)], 0.0)


def test_a_gap_or_a_sample_without_wind_restarts_the_lags():
    f = GustRateFilter(SPAN, max_gap=0.1)
    speed = 40.0
    tau_q = PITCH_LAG * SPAN / speed                             # 0.32 s: 96 steps settle
    n = 200
    steady = f.filter(np.arange(n) * 10_000_000, np.full(n, speed), np.zeros((n, 3)),
                      np.zeros((n, 3)))
    assert np.all(np.isfinite(steady[96:]))
    # After a gap the lags start again from zero, and their rates are given once settled:
    # a wind ramping at (v̇, ẇ) = (4, 8) m/s² from the gap on gives the closed form's
    # −8/40 (1 − e^(−t/τ_q)) there, t from the restarted run's first sample.
    t = np.arange(n) * 0.01
    stamps = 5_000_000_000 + np.arange(n) * 10_000_000
    after_gap = f.filter(stamps, np.full(n, speed), _wind(1.0 + 4.0 * t, 2.0 + 8.0 * t),
                         np.zeros((n, 3)))
    settled = t >= SETTLE_LAGS * tau_q + 1e-9
    assert np.all(np.isnan(after_gap[~settled]))
    np.testing.assert_allclose(after_gap[settled, 0],
                               -8.0 / speed * (1 - np.exp(-t[settled] / tau_q)), rtol=1e-9)
    # A sample without wind restarts them too.
    wind = _wind(np.ones(n), np.ones(n))
    wind[0] = np.nan
    missing = f.filter(stamps + 4_000_000_000, np.full(n, speed), wind, np.zeros((n, 3)))
    assert np.all(np.isnan(missing[:97])) and np.all(missing[97:] == 0.0)


def test_a_steady_wind_seen_from_a_turning_body_gives_no_gust():
    # A wind fixed in the world, seen from a body pitching at 0.3 rad/s, turns in body axes:
    # the lags must see none of it. The ω × W term is averaged over each 10 ms step, exact to
    # second order: the residue is ~(q h)² / 12 = 8e-7 of the q u / V = 0.03 rad/s it
    # cancels, 2e-8 rad/s; 1e-6 rad/s leaves margin and fails an uncancelled turn by 3e4.
    t = np.arange(0, 300) * 0.01
    theta = 0.3 * t
    world = np.array([5.0, 2.0])                                 # north, down (m/s)
    u = np.cos(theta) * world[0] - np.sin(theta) * world[1]
    w = np.sin(theta) * world[0] + np.cos(theta) * world[1]
    wind = np.column_stack([u, np.zeros_like(t), w])
    rates = np.column_stack([np.zeros_like(t), np.full_like(t, 0.3), np.zeros_like(t)])
    out = GustRateFilter(SPAN, max_gap=0.1).filter((t * NS).astype(np.int64),
                                                   np.full(len(t), 50.0), wind, rates)
    given = np.isfinite(out).all(axis=1)
    assert given.sum() > 200                        # all but the lags' settling
    np.testing.assert_allclose(out[given], 0.0, atol=1e-6)


@dataclass(frozen=True)
class GustyFlight(AnalyticFlight):
    """The analytic flight in a wind whose body v and w components oscillate."""

    def wind(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) body FRD wind, m/s."""
        return np.stack([np.full_like(t, 1.5), 0.8 * np.sin(2.0 * t), 0.6 * np.sin(2.6 * t)], -1)

    def wind_dot(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) m/s²."""
        return np.stack([np.zeros_like(t), 1.6 * np.cos(2.0 * t), 1.56 * np.cos(2.6 * t)], -1)

    def message(self, kind: str, t_ns: int) -> object:
        if kind != 'odom':
            return super().message(kind, t_ns)
        t = np.array([t_ns / NS])
        ground = self.air_velocity(t)[0] + self.wind(t)[0]
        return odom(t_ns, frd_to_flu(ground), self.altitude(t)[0],
                    orientation=(0.02, -0.05, 0.3, 0.95))


def _reference(flight: GustyFlight, t: np.ndarray, dt: float = 1e-4) -> np.ndarray:
    """(N, 2) q_g, r_g at ``t`` by RK4 on dy/dt = (target − y) / τ(t) from the first time."""
    def slope(s: float, y: np.ndarray) -> np.ndarray:
        ts = np.array([s])
        speed = float(np.linalg.norm(flight.air_velocity(ts)[0]))
        # The wind's change in a non-rotating frame: its body change plus ω × W.
        w_dot = flight.wind_dot(ts)[0] + np.cross(flight.rates(ts)[0], flight.wind(ts)[0])
        target = np.array([-w_dot[2] / speed, w_dot[1] / speed])
        return (target - y) / (np.array([PITCH_LAG, YAW_LAG]) * TEST_VEHICLE.span / speed)

    y = np.zeros(2)
    out = np.empty((len(t), 2))
    s = t[0] - 3.0                        # 3 s of lead-in: > 10 time constants (~0.2 s)
    for i, end in enumerate(t):
        while s < end - 1e-12:
            h = min(dt, end - s)
            k1 = slope(s, y)
            k2 = slope(s + h / 2, y + h / 2 * k1)
            k3 = slope(s + h / 2, y + h / 2 * k2)
            k4 = slope(s + h, y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            s += h
        out[i] = y
    return out


def test_sampled_gust_inputs_follow_the_wind_lag_equations():
    flight = GustyFlight()
    config = SamplerConfig(inputs=('q_gust_hat', 'airspeed', 'r_gust_hat'),
                           with_coefficients=False, differentiator='centred',
                           use_air_velocity=True)
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    messages = flight.messages({'imu': 0.01, 'odom': 0.01, 'air_velocity': 0.01}, 6.0)
    samples = [s for kind, _, msg in messages for s in sampler.add(kind, msg)] + sampler.flush()
    t = np.array([s.stamp for s in samples])
    x = np.array([s.inputs for s in samples])
    keep = t > t[0] + 2.0                 # the filter's start-up (state = first target) decays
    reference = _reference(flight, t[keep])
    speed = x[keep, 1]
    expected_q = reference[:, 0] * TEST_VEHICLE.chord / (2 * speed)
    expected_r = reference[:, 1] * TEST_VEHICLE.span / (2 * speed)
    # The sampler takes the wind's change over each 10 ms step (exact for a straight line) and
    # integrates the lag of that held rate exactly; on these sinusoids what is left is second
    # order in ω·h, (ω·h)² = 7e-4 at 2.6 rad/s (measured: 2.2e-4 of the amplitude). 0.2 % of
    # the amplitude covers it with margin and fails a rate held half a step off (ω·h/2 = 1.3 %,
    # what a differentiated wind held over the step gave) as well as a sign or lag error.
    for got, want in ((x[keep, 0], expected_q), (x[keep, 2], expected_r)):
        amplitude = np.max(np.abs(want))
        assert amplitude > 0
        np.testing.assert_allclose(got, want, atol=0.002 * amplitude)
    # Etkin's sign: a vertical wind growing along the path is a nose-down air rotation. The
    # lag's phase (atan(ωτ) = 25° at 2.6 rad/s) leaves a correlation of about cos 25° = 0.9
    # with the unlagged rate; the wrong sign would give -0.9.
    assert np.corrcoef(x[keep, 0], -flight.wind_dot(t[keep])[:, 2])[0, 1] > 0.5


def test_the_sampler_drops_a_runs_first_lags_as_settling():
    flight = GustyFlight()
    config = SamplerConfig(inputs=('q_gust_hat', 'airspeed'), with_coefficients=False,
                           use_air_velocity=True)
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    messages = list(flight.messages({'imu': 0.01, 'odom': 0.01, 'air_velocity': 0.01}, 3.0))
    samples = [s for kind, _, msg in messages for s in sampler.add(kind, msg)] + sampler.flush()
    # No differentiator (inputs only): the samples start where the lags have settled, three
    # pitch lags after the first aligned state (0.6 s here), and each state before is counted.
    speed = samples[0].inputs[1]
    settle = SETTLE_LAGS * PITCH_LAG * TEST_VEHICLE.span / speed
    start = min(t for _, t, _ in messages) / NS
    # The first state has no step behind it; the settling ends within the step that
    # completes three lags: one 10 ms step either way.
    assert samples[0].stamp - start == pytest.approx(settle + 0.01, abs=0.01)
    assert sampler.counters['gust_settling'] == pytest.approx(settle / 0.01, abs=1.0)
    assert sampler.counters['samples'] == len(samples) > 200


def test_the_cross_product_removes_a_steady_wind_seen_from_a_turning_body():
    rng = np.random.default_rng(0)
    wind, rates = rng.normal(size=(50, 3)) * 5.0, rng.normal(size=(50, 3)) * 0.5
    body_change = -np.cross(rates, wind)[:, 1:]          # a wind fixed in the world
    # ω × W cancels exactly, up to rounding of products of size 2.5 m/s² (1e-12 with margin).
    np.testing.assert_allclose(wind_rates(wind, body_change, rates), 0.0, atol=1e-12)


@dataclass(frozen=True)
class SteadyWindFlight(GustyFlight):
    """Pitching at a constant 0.3 rad/s through a steady world wind (5, 0, 2) m/s at t = 0.

    Seen from the body the wind turns: u̇ = −q w, ẇ = q u, solved in closed form.
    """

    def rates(self, t: np.ndarray) -> np.ndarray:
        return np.stack([np.zeros_like(t), np.full_like(t, 0.3), np.zeros_like(t)], -1)

    def rates_dot(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((len(t), 3))

    def wind(self, t: np.ndarray) -> np.ndarray:
        c, s = np.cos(0.3 * t), np.sin(0.3 * t)
        return np.stack([5.0 * c - 2.0 * s, np.zeros_like(t), 2.0 * c + 5.0 * s], -1)

    def wind_dot(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) m/s², the body components' change: −ω × W."""
        return -np.cross(self.rates(t), self.wind(t))


def test_a_steady_wind_is_no_gust_however_the_body_turns():
    flight = SteadyWindFlight()
    config = SamplerConfig(inputs=('q_gust_hat', 'airspeed'), with_coefficients=False,
                           differentiator='centred', use_air_velocity=True)
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    messages = flight.messages({'imu': 0.01, 'odom': 0.01, 'air_velocity': 0.01}, 4.0)
    x = np.array([s.inputs for s in [s for kind, _, msg in messages
                                     for s in sampler.add(kind, msg)] + sampler.flush()])
    # Differentiated in body axes alone, the turning wind would read q·u / V: up to 0.3 × 5.4 /
    # 25 rad/s, a q_gust_hat of 5e-4 here. With ω × W added back it is zero but for the
    # 11-sample cubic's derivative error on 0.3 rad/s sinusoids (~1e-9 of the amplitude);
    # 1e-3 of the turning reading is far above that and far below a missing term.
    turning = 0.3 * 5.4 / 25.0 * TEST_VEHICLE.chord / (2 * 25.0)
    assert np.max(np.abs(x[:, 0])) < 1e-3 * turning


def test_gust_inputs_need_the_air_velocity_topic(tmp_path):
    with pytest.raises(ConfigError, match='q_gust_hat need the wind.*air_velocity is ignore'):
        SamplerConfig(inputs=('alpha', 'q_gust_hat'), use_air_velocity=False)
    flight = GustyFlight()
    bag = tmp_path / 'no_air'
    with BagWriter(bag) as writer:
        for kind, t_ns, msg in flight.messages({'imu': 0.01, 'odom': 0.01}, 1.0):
            writer.write(kind, t_ns, msg)
    with pytest.raises(BagError,
                       match='no /air_velocity topic, and the inputs r_gust_hat need the wind'):
        sample_bag(bag, TEST_VEHICLE, SamplerConfig(inputs=('alpha', 'r_gust_hat'),
                                                    with_coefficients=False))
    # Replay (the estimator's path) names the topic too, instead of dropping every sample.
    x = np.array([[0.05, 1e-4, 25.0]]) + np.random.default_rng(0).normal(size=(50, 3)) * 0.01
    model = fitted_model(('alpha', 'q_gust_hat', 'airspeed'), ('CL',), x)
    save_model(model, tmp_path / 'm.pt')
    params = tmp_path / 'vehicle.yaml'     # the vehicle alone: replay takes the model's names
    params.write_text('/**:\n  ros__parameters:\n    vehicle:\n' + ''.join(
        f'      {k}: {v}\n' for k, v in TEST_VEHICLE.to_parameters().items()))
    with pytest.raises(BagError, match='required topic.*air_velocity'):
        replay_bag(bag, params, tmp_path / 'm.pt', tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_training_samples_carry_the_roll_gust_exposure_of_their_measured_wind(tmp_path):
    flight = GustyFlight()
    bag = tmp_path / 'gusty'
    with BagWriter(bag) as writer:
        for kind, t_ns, msg in flight.messages(
                {'imu': 0.01, 'odom': 0.01, 'air_velocity': 0.01, 'controls': 0.01}, 3.0):
            writer.write(kind, t_ns, msg)
    config = SamplerConfig(inputs=('p_hat', 'airspeed', 'aileron'), coefficients=('Cl',),
                           differentiator='centred', use_air_velocity=True, use_thrust=False,
                           roll_gust=True)
    samples = sample_bag(bag, TEST_VEHICLE, config)
    assert samples.roll_gust is not None and len(samples) > 200
    t, speed = samples.stamps, samples.input('airspeed')
    b = TEST_VEHICLE.span
    # Every stream is stamped on the same 10 ms grid, so no interpolation: rounding only.
    np.testing.assert_allclose(samples.roll_gust[:, 0], flight.wind(t)[:, 2], atol=1e-9)
    scale = flight.altitude(t)                     # below 1000 ft MIL-F-8785C's L_w is h
    np.testing.assert_allclose(samples.roll_gust[:, 1], 1.9 ** 2 / (scale * b)
                               * (b / (2 * speed)) ** 2, rtol=1e-9)
    roll_inertia = TEST_VEHICLE.ixx - TEST_VEHICLE.ixz ** 2 / TEST_VEHICLE.izz
    np.testing.assert_allclose(samples.roll_gust[:, 2], 0.6 * speed ** 2 * TEST_VEHICLE.wing_area
                               * b ** 2 / (2 * speed * roll_inertia), rtol=1e-9)
    np.testing.assert_allclose(samples.roll_gust[:, 3], 2.6 * speed / np.sqrt(scale * b),
                               rtol=1e-9)
    # Not asked for (the streaming default), without p̂, or without coefficients (the live
    # estimator), no exposure is computed.
    assert sample_bag(bag, TEST_VEHICLE, replace(config, roll_gust=False)).roll_gust is None
    assert sample_bag(bag, TEST_VEHICLE, replace(config, inputs=('airspeed', 'aileron'))
                      ).roll_gust is None
    assert sample_bag(bag, TEST_VEHICLE, replace(config, with_coefficients=False)
                      ).roll_gust is None
