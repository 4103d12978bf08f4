"""The roughness guard: slopes the flight cannot resolve go to least squares.

Two signatures of errors in the input variables: a slope that varies on the scale of the input
noise (roughness), and one that is shallower where the flight sat at trim than in its
manoeuvres (the trim dip).
"""

from dataclasses import replace
import math

import numpy as np
import pytest
import torch

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.envelope import Envelope
from aero_sysid.identification.model import AeroModel, ModelConfig, Standardiser
from aero_sysid.identification.network import EnsembleMLP
from aero_sysid.identification.training import (
    DIP_LIMIT,
    fit_model,
    IncrementalTrainer,
    ROUGHNESS_LIMIT,
    slope_roughness,
    SLOPE_SIZE,
    STRUCTURE_RATIO,
    TAIL_ROWS,
    TrainingConfig,
    trim_dip,
)
from aero_sysid.sampling.samples import SampleSet

CONFIG = TrainingConfig(hidden=(32, 32), weight_decay=1e-5, ensemble=1, max_epochs=800,
                        validation_blocks=3, seed=0)
LIFT_SLOPE = 5.0      # /rad, the synthetic flights' truth
TRIM = 0.05           # rad
VANE_NOISE = 0.001    # rad
ROLL_DAMPING = -0.5   # Cl_p̂, the kinked roll flight's truth


def _flight(alpha: np.ndarray, lift: np.ndarray, seed: int) -> SampleSet:
    """50 Hz samples of (alpha, airspeed) → CL: vane noise on α, label noise 0.002, no V effect."""
    rng = np.random.default_rng(seed)
    n = len(alpha)
    inputs = np.column_stack([alpha + VANE_NOISE * rng.standard_normal(n),
                              40.0 + 0.05 * rng.standard_normal(n)])
    labels = (lift + 0.002 * rng.standard_normal(n))[:, None]
    return SampleSet(np.arange(n) * 0.02, inputs, labels, ('alpha', 'airspeed'), ('CL',))


def calm_flight(seed: int = 0) -> SampleSet:
    """A calm-air flight test: at trim (α spread half the vane noise) but for five short pulls."""
    rng = np.random.default_rng(seed + 100)
    alpha = TRIM + 0.0005 * rng.standard_normal(3000)
    for c in range(5):
        start = 300 + 550 * c
        alpha[start:start + 60] += 0.04 * np.sin(np.linspace(0.0, np.pi, 60)) * (-1) ** c
    return _flight(alpha, 0.2 + LIFT_SLOPE * alpha, seed)


def wandering_trim_flight(seed: int = 0) -> SampleSet:
    """Calm air, but the trim α wanders slowly (2 s moving average, std twice the vane noise)."""
    rng = np.random.default_rng(seed + 100)
    wander = np.convolve(rng.standard_normal(3099), np.ones(100), mode='valid')
    alpha = TRIM + 2.0 * VANE_NOISE * wander / np.std(wander)
    for c in range(5):
        start = 300 + 550 * c
        alpha[start:start + 60] += 0.04 * np.sin(np.linspace(0.0, np.pi, 60)) * (-1) ** c
    return _flight(alpha, 0.2 + LIFT_SLOPE * alpha, seed)


def stall_flight(seed: int = 0) -> SampleSet:
    """Slow sweeps over 0-16° with a lift break above 10° (a real, wide nonlinearity)."""
    t = np.arange(3000) * 0.02
    alpha = np.radians(8.0) * (1.0 + np.sin(2.0 * np.pi * t / 20.0))
    lift = 0.2 + LIFT_SLOPE * alpha - 120.0 * np.maximum(alpha - np.radians(10.0), 0.0) ** 2
    return _flight(alpha, lift, seed)


def kinked_roll_flight(seed: int = 0) -> SampleSet:
    """(β, p̂) → Cl = 0.4 |β| − 0.5 p̂: a roll moment V-shaped in β (JSBSim's DHC6 at its trim α).

    β sits at 0 (spread half the vane noise) but for ten sideslips of ±0.05 rad; the roll rate
    is a 3.7 s sine plus 0.3 |β| (the pilot's roll in the sideslips), so least squares, which
    has no |β|, loads part of it onto the p̂ slope.
    """
    rng = np.random.default_rng(seed + 200)
    n = 3000
    t = np.arange(n) * 0.02
    beta = 0.5 * VANE_NOISE * rng.standard_normal(n)
    for c in range(10):
        start = 150 + 280 * c
        beta[start:start + 100] += 0.05 * np.sin(np.linspace(0.0, np.pi, 100)) * (-1) ** c
    p_hat = 0.02 * np.sin(2.0 * np.pi * t / 3.7) + 0.3 * np.abs(beta)
    inputs = np.column_stack([beta + VANE_NOISE * rng.standard_normal(n),
                              p_hat + 1e-4 * rng.standard_normal(n)])
    labels = (0.4 * np.abs(beta) + ROLL_DAMPING * p_hat + 0.0005 * rng.standard_normal(n))
    return SampleSet(t, inputs, labels[:, None], ('beta', 'p_hat'), ('Cl',))


def test_slope_roughness_is_the_analytic_change_of_one_tanh_units_slope():
    net = EnsembleMLP(2, 1, (1,), linear_path=True)
    c, w, b = 0.7, 3.0, 0.4
    with torch.no_grad():
        net.weights[0][:] = torch.tensor([[[w, 0.0]]], dtype=torch.float64)   # input 0 only
        net.biases[0][:] = b
        net.weights[1][:] = c
        net.biases[1][:] = 0.0
        net.linear[:] = torch.tensor([[[0.2, 0.5]]], dtype=torch.float64)
    x = np.random.default_rng(0).uniform(-1.5, 1.5, (400, 2))
    # Output scale 2: the slopes' size is in output standard deviations per input one.
    config = ModelConfig(('alpha', 'airspeed'), ('CL',), (1,), 'tanh', True, 1,
                         Standardiser(np.zeros(2), np.ones(2)),
                         Standardiser(np.zeros(1), np.full(1, 2.0)),
                         Envelope.from_inputs(x, ('alpha', 'airspeed')))
    model = AeroModel(config, net.state_dict())
    sigma = np.array([0.05, 0.1])
    rough, size = slope_roughness(model, x, sigma, ())

    def slope(x0: np.ndarray) -> np.ndarray:     # d/dx0 of 2 (0.2 x0 + c tanh(w x0 + b))
        return 2.0 * (0.2 + c * w / np.cosh(w * x0 + b) ** 2)
    change = np.median(np.abs(slope(x[:, 0] + sigma[0]) - slope(x[:, 0] - sigma[0])))
    rms = np.sqrt(np.mean(slope(x[:, 0]) ** 2))
    # Forward-mode Jacobians against the analytic slope: float64 rounding only.
    assert size[0, 0] == pytest.approx(rms / 2.0, rel=1e-9)
    assert rough[0, 0] == pytest.approx(change / rms, rel=1e-9)
    # Input 1 enters linearly through the path only: a constant slope, no roughness.
    assert size[0, 1] == pytest.approx(0.5, rel=1e-9)
    assert rough[0, 1] == pytest.approx(0.0, abs=1e-9)
    # An input the MLP is told not to see is not judged at all.
    assert slope_roughness(model, x, sigma, (0,))[0][0, 0] == 0.0


def test_a_lift_slope_flattened_at_trim_goes_to_least_squares():
    samples = calm_flight()
    ols = OlsModel.fit(samples)
    unguarded, report = fit_model(samples, replace(CONFIG, roughness_limit=math.inf,
                                                   dip_limit=math.inf))
    at_trim = np.abs(samples.input('alpha') - TRIM) < 2 * VANE_NOISE
    slope = unguarded.evaluate(samples.inputs)[1][at_trim, 0, 0]
    # Without the guard the network validates better and is kept, but it has learnt the best
    # predictor from a noisy vane: flat where the flight sat (the mechanism, measured on JSBSim
    # calm-air flights), under half the truth at trim.
    assert report.fallback_outputs == ()
    assert np.median(slope) < 0.5 * LIFT_SLOPE
    assert report.slope_roughness['CL']['alpha'] > 1.0
    guarded, report = fit_model(samples, CONFIG)
    assert report.fallback_outputs == report.rough_outputs == ('CL',)
    # The guarded model is OLS: its slope is the least-squares slope everywhere (numpy's OLS
    # against the network's linear path in torch: rounding), which errors in variables bias
    # by the noise-to-spread ratio only (here 1.3 %).
    jac = guarded.evaluate(samples.inputs)[1][:, 0, 0]
    np.testing.assert_allclose(jac, ols.theta[0, 1], rtol=1e-9)
    assert ols.theta[0, 1] == pytest.approx(LIFT_SLOPE, rel=0.03)


def test_trim_dip_compares_the_central_half_with_the_shallower_manoeuvre_side():
    # 900 rows in [-1, 1] (the trim cluster), 50 below -5 and 50 above 5 (the manoeuvres):
    # the quartiles lie inside the cluster (about ±0.56) and Tukey's fences (about ±2.2) between
    # it and the manoeuvres, so every median is of a constant and exact.
    x = np.concatenate([np.linspace(-1.0, 1.0, 900), np.full(50, -6.0), np.full(50, 6.0)])
    centre, low, high = np.abs(x) <= 1.0, x < -5.0, x > 5.0

    def slopes(c: float, lo: float, hi: float) -> np.ndarray:     # (N, 1 output, 1 input)
        return np.select([centre, low, high], [c, lo, hi])[:, None, None]
    noise = np.array([0.2])                 # inter-quartile range 1.11 < NARROW_SPREAD x 0.2
    rows = x[:, None]
    assert trim_dip(slopes(2.0, 4.0, 5.0), rows, noise, ())[0, 0] == pytest.approx(0.5)
    assert trim_dip(slopes(-2.0, -5.0, -4.0), rows, noise, ())[0, 0] == pytest.approx(0.5)
    # A centre steeper than the manoeuvres (a lift curve bending over in them) is no dip.
    assert trim_dip(slopes(6.0, 4.0, 5.0), rows, noise, ())[0, 0] == pytest.approx(-0.5)
    # Signs that differ are not errors in variables (they shrink a slope, never turn it round).
    assert trim_dip(slopes(2.0, -4.0, 5.0), rows, noise, ())[0, 0] == 0.0
    assert trim_dip(slopes(-2.0, 4.0, 5.0), rows, noise, ())[0, 0] == 0.0
    # Both manoeuvre sides are needed (TAIL_ROWS rows each): a slope steeper on one side only
    # is a slope that changes along the input, not a dip at trim.
    few = ~high | (np.cumsum(high) <= TAIL_ROWS - 1)
    assert trim_dip(slopes(2.0, 4.0, 5.0)[few], rows[few], noise, ())[0, 0] == 0.0
    enough = ~high | (np.cumsum(high) <= TAIL_ROWS)
    assert trim_dip(slopes(2.0, 4.0, 5.0)[enough], rows[enough], noise, ())[0, 0] == \
        pytest.approx(0.5)
    # Not judged: a central half wider than NARROW_SPREAD noise stds, no noise, a linear input.
    assert trim_dip(slopes(2.0, 4.0, 5.0), rows, np.array([0.1]), ())[0, 0] == 0.0
    assert trim_dip(slopes(2.0, 4.0, 5.0), rows, np.array([0.0]), ())[0, 0] == 0.0
    assert trim_dip(slopes(2.0, 4.0, 5.0), rows, noise, (0,))[0, 0] == 0.0


def test_a_lift_slope_shallow_across_a_trim_wider_than_the_noise_goes_to_least_squares():
    samples = wandering_trim_flight()
    unguarded, report = fit_model(samples, replace(CONFIG, dip_limit=math.inf))
    alpha = samples.input('alpha')
    core = (alpha > np.percentile(alpha, 25)) & (alpha < np.percentile(alpha, 75))
    slope = unguarded.evaluate(samples.inputs)[1][core, 0, 0]
    # The trim spreads over twice the vane noise, so the posterior mean's slope there is
    # 2² / (2² + 1) = 0.8 of the truth (Tweedie): smooth on the scale of the noise, so the
    # roughness passes it (measured 0.055-0.096 over seeds 0-2), but 20-24 % shallow where
    # the flight sat (dip 0.18-0.22) and right in the pulls.
    assert report.fallback_outputs == ()
    assert report.slope_roughness['CL']['alpha'] < ROUGHNESS_LIMIT
    assert report.slope_dip['CL']['alpha'] > DIP_LIMIT
    assert np.median(slope) < 0.85 * LIFT_SLOPE
    guarded, report = fit_model(samples, CONFIG)
    assert report.fallback_outputs == report.rough_outputs == ('CL',)
    # OLS: its errors-in-variables bias is the noise over the whole flight's spread (1.3 %).
    jac = guarded.evaluate(samples.inputs)[1][:, 0, 0]
    assert np.median(jac) == pytest.approx(LIFT_SLOPE, rel=0.03)


def test_a_lift_break_wider_than_the_noise_keeps_the_network():
    samples = stall_flight()
    model, report = fit_model(samples, CONFIG)
    assert report.fallback_outputs == report.rough_outputs == ()
    # The α slope changes by well under 1 % of its size across ± one vane-noise σ (a break
    # over degrees, not over the noise); airspeed, which CL does not depend on, has a rough
    # but negligible slope and is not judged.
    assert report.slope_roughness['CL']['alpha'] < 0.05
    jac = model.evaluate(samples.inputs)[1]
    speed_size = np.sqrt(np.mean(jac[:, 0, 1] ** 2)) * np.std(samples.input('airspeed'))
    assert speed_size / np.std(samples.coefficient('CL')) < SLOPE_SIZE
    # And the network, not OLS's one slope, has the break: above 12° the true slope is
    # 5 - 240 (α - 10°), at least 1.4/rad below OLS's.
    high = samples.input('alpha') > np.radians(12.0)
    truth = LIFT_SLOPE - 240.0 * (samples.input('alpha')[high] - np.radians(10.0))
    ols = OlsModel.fit(samples).theta[0, 1]
    network_error = np.median(np.abs(jac[high, 0, 0] - truth))
    assert network_error < 0.25 * np.median(np.abs(ols - truth))


def test_the_on_line_trainer_measures_the_noise_on_its_stream_and_guards_the_same_way():
    samples = calm_flight()
    trainer = IncrementalTrainer(CONFIG, samples.input_names, samples.coefficient_names,
                                 buffer_size=4000, validation_block=250)
    for lo in range(0, len(samples), 50):            # the sampler's batches, in time order
        trainer.add(samples.subset(np.arange(lo, min(lo + 50, len(samples)))))
    # The noise of the stream, not of the buffer: the one-shot measurement of the same series.
    np.testing.assert_allclose(trainer.samples().noise_variance(), samples.noise_variance(),
                               rtol=1e-12)
    # 3000 rows: the roughness is measured on 2048 of them, evenly spaced (the time budget).
    assert trainer.update(time_budget_s=60.0) is not None
    assert trainer.last_report.rough_outputs == ('CL',)


def test_a_kink_the_network_resolves_keeps_the_network_despite_its_roughness():
    samples = kinked_roll_flight()
    config = replace(CONFIG, mlp_inputs=('beta',))          # p̂ linear, one slope
    ols = OlsModel.fit(samples)
    model, report = fit_model(samples, config)
    # The β slope flips sign across the kink, within a vane-noise σ of where the flight sat:
    # as rough as errors in variables make a slope. But least squares, with no |β|, cannot
    # predict the sideslips' roll moment: the network validates at under a tenth of its error
    # (errors in variables gain a flexible fit 2-27 %, docs/results.md), so it is kept.
    assert report.slope_roughness['Cl']['beta'] > ROUGHNESS_LIMIT
    assert report.validation_rmse['Cl'] < STRUCTURE_RATIO * report.ols_validation_rmse['Cl']
    assert report.fallback_outputs == report.rough_outputs == ()
    assert report.structured_outputs == ('Cl',)
    # Its roll damping is the truth's (the linear path's one slope; 1 % for the label and
    # gyro noise, measured 0.2 % over seeds 0-2), where least squares' is a third short.
    slope = model.evaluate(samples.inputs)[1][:, 0, 1]
    np.testing.assert_allclose(slope, ROLL_DAMPING, rtol=0.01)
    assert abs(ols.theta[0, 2] - ROLL_DAMPING) > 0.3 * abs(ROLL_DAMPING)
    # structure_ratio 0 is the roughness guard without the exception: Cl goes to OLS.
    model, report = fit_model(samples, replace(config, structure_ratio=0.0))
    assert report.fallback_outputs == report.rough_outputs == ('Cl',)
    assert report.structured_outputs == ()
    np.testing.assert_allclose(model.evaluate(samples.inputs)[1][:, 0, 1], ols.theta[0, 2],
                               rtol=1e-9)
