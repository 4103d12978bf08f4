"""Per-sample σ: member spread, the Cramér–Rao floor, errors in variables, identifiability.

- The stacked network gives each member's outputs and Jacobians (checked against torch autograd
  on the member alone); its mean is the merged model's estimate.
- The noise model of a linear model is OLS's coloured Cramér–Rao covariance exactly, and the
  input-noise estimate recovers a known white-noise variance.
- A model without a noise model gets σ = NaN and status 'ok'; the noise model survives the
  checkpoint round trip.
- A flight that holds the elevator: Cm/elevator is flagged not identifiable, Cm/alpha is not.
- A yaw damper in the loop (rudder tied to yaw rate): the yaw derivatives come out flagged, not
  reported with confidence; with the rudder free they are identified.
- A slope where the network and OLS disagree carries their difference in its σ.
"""

import numpy as np
import pytest
import torch

from aero_sysid.estimation.estimator import derivative_verdicts, Estimator
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.checkpoint import model_from_bytes, model_to_bytes
from aero_sysid.identification.uncertainty import (
    METADATA_KEY,
    NoiseModel,
    slope_disagreements,
    UncertainModel,
    with_uncertainty,
)
from aero_sysid.sampling.samples import Sample, SampleSet

from model_factories import INPUTS, inputs, linear_model, OUTPUTS, random_model


def _flight(n: int = 4000, *, elevator_held: bool = False, seed: int = 3) -> SampleSet:
    """A smooth, time-ordered linear flight at 100 Hz with white label noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    x = np.column_stack([0.08 + 0.04 * np.sin(1.3 * t), 0.004 * np.sin(2.1 * t + 1.0),
                         25.0 + 3.0 * np.sin(0.31 * t), -0.02 + 0.03 * np.sin(1.7 * t + 2.0),
                         0.5 + 0.2 * np.sin(0.53 * t + 0.5)])
    if elevator_held:
        x[:, 3] = -0.02 + 1e-4 * rng.normal(size=n)    # servo noise only
    slopes = np.array([[5.0, 7.0, 0.0, 0.4, 0.0], [0.3, 0.0, 0.0, 0.0, 0.0],
                       [-0.7, -11.0, 0.0, -1.0, 0.0]])
    y = np.array([0.3, 0.03, 0.0]) + x @ slopes.T + 0.01 * rng.normal(size=(n, 3))
    return SampleSet(t, x, y, INPUTS, OUTPUTS)


def test_member_outputs_and_jacobians_match_autograd_and_the_merged_mean():
    model = random_model((8, 6), 'tanh', members=3, seed=4)
    noise = NoiseModel(np.zeros((3, 6, 6)), np.zeros(3), np.zeros((3, 5)), 1, np.zeros((3, 5)))
    um = UncertainModel(model.with_metadata(**{METADATA_KEY: noise.to_dict()}))
    x = inputs(5, seed=2)
    net, cfg = model.network(), model.config
    mu_x, sd_x = torch.from_numpy(cfg.input_scaler.mean), torch.from_numpy(cfg.input_scaler.scale)
    mu_y, sd_y = (torch.from_numpy(cfg.output_scaler.mean),
                  torch.from_numpy(cfg.output_scaler.scale))
    for row in x:
        y, jac, y_std, j_std = um.evaluate_one(row)
        per_member = []
        for m in range(3):
            def f(v, m=m):
                return mu_y + sd_y * net(((v - mu_x) / sd_x).reshape(1, -1))[m, 0]
            per_member.append(torch.func.jacfwd(f)(torch.from_numpy(row)).detach().numpy())
        per_member = np.stack(per_member)
        # Rounding only: two evaluations of the same float64 arithmetic in another order.
        np.testing.assert_allclose(j_std, per_member.std(axis=0, ddof=1), rtol=1e-9, atol=1e-12)
        merged_y, merged_j = model.evaluate_one(row)
        np.testing.assert_allclose(y, merged_y, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(jac, merged_j, rtol=1e-12, atol=1e-12)
    # The batched path (per-member reverse mode) agrees with the single-sample forward mode.
    batched = um.evaluate(x)
    single = [np.stack(a) for a in zip(*(um.evaluate_one(row) for row in x))]
    for a, b in zip(batched, single):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)   # rounding only


def test_noise_model_of_a_linear_model_is_the_ols_cramer_rao_covariance():
    flight = _flight()
    ols = OlsModel.fit(flight)
    model = linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs)
    noise = NoiseModel.from_model(with_uncertainty(model, flight))
    # The model's residuals are OLS's, so the refit on them carries OLS's covariance; the
    # tolerance covers the residual refit's rounding (its theta is ~1e-15, not 0).
    np.testing.assert_allclose(noise.covariance, ols.covariance, rtol=1e-6)
    np.testing.assert_allclose(noise.residual_std, ols.residual_std, rtol=1e-9)
    # Noise-free smooth inputs: no errors-in-variables bias beyond 1e-3 of any slope.
    assert np.all(np.abs(noise.slope_bias) <= 1e-3 * np.abs(ols.theta[:, 1:]).max())


def test_a_model_without_a_noise_model_has_nan_sigma_and_the_noise_model_survives_a_checkpoint():
    flight = _flight(800)
    ols = OlsModel.fit(flight)
    plain = linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs)
    sample = Sample(1.0, flight.inputs[400], None)
    est = Estimator(plain).estimate(sample)
    assert np.all(np.isnan(est.coefficients_std)) and np.all(np.isnan(est.jacobian_std))
    assert est.status()[:2] == (0, 'ok') and est.not_identifiable == ()
    many = Estimator(plain).estimate_many([sample])[0]
    assert np.all(np.isnan(many.jacobian_std))
    model = with_uncertainty(plain, flight)
    loaded = model_from_bytes(model_to_bytes(model))
    a, b = Estimator(model).estimate(sample), Estimator(loaded).estimate(sample)
    np.testing.assert_array_equal(a.jacobian_std, b.jacobian_std)   # JSON floats round-trip
    # One member: σ is the floor alone, sqrt(Cov_ii + bias²) for a derivative.
    noise = NoiseModel.from_model(model)
    np.testing.assert_allclose(a.jacobian_std ** 2, np.diagonal(
        noise.covariance, axis1=1, axis2=2)[:, 1:] + noise.slope_bias ** 2, rtol=1e-12)
    assert a.derivative_std_array().rows == a.derivative_array().rows
    assert a.coefficient_std_array().values.shape == (3,)
    # A malformed entry is no noise model: σ NaN, never a crash.
    broken = plain.with_metadata(**{METADATA_KEY: {'covariance': [1.0]}})
    assert np.all(np.isnan(Estimator(broken).estimate(sample).jacobian_std))


def test_a_flight_with_the_elevator_held_flags_cm_elevator_not_cm_alpha():
    flight = _flight(elevator_held=True)
    ols = OlsModel.fit(flight)
    model = with_uncertainty(linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs),
                             flight)
    est = Estimator(model).estimate(Sample(1.0, flight.inputs[100], None))
    assert 'Cm/elevator' in est.not_identifiable and 'Cm/alpha' not in est.not_identifiable
    level, message, _ = est.status()
    assert level == 1 and message.startswith('not identifiable: ') and 'Cm/elevator' in message
    assert est.valid
    lines = {line.split()[0]: line for line in derivative_verdicts(model, flight.inputs)}
    assert lines['Cm/elevator'].endswith('not identifiable')
    assert lines['Cm/alpha'].endswith(' identified')
    # The same flight with the elevator moving: nothing flagged.
    moving = _flight()
    ols = OlsModel.fit(moving)
    model = with_uncertainty(linear_model(ols.theta[:, 1:], ols.theta[:, 0], moving.inputs),
                             moving)
    assert Estimator(model).estimate(Sample(1.0, moving.inputs[100], None)).status()[1] == 'ok'


LATERAL = (('beta', 'p_hat', 'r_hat', 'aileron', 'rudder'), ('CY', 'Cl', 'Cn'))


def _lateral_flight(damper: bool, n: int = 4000, seed: int = 5) -> SampleSet:
    """A linear lateral flight at 100 Hz; with ``damper`` the rudder follows -1.2 r_hat."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    x = np.column_stack([0.05 * np.sin(0.9 * t), 0.01 * np.sin(2.3 * t + 0.4),
                         0.008 * np.sin(1.1 * t + 1.3), 0.03 * np.sin(1.9 * t + 2.1),
                         0.04 * np.sin(0.7 * t + 0.2)])
    if damper:   # R² of rudder on yaw rate ~ 0.999, as a yaw damper makes it
        x[:, 4] = -1.2 * x[:, 2] + 2e-4 * rng.normal(size=n)
    slopes = np.array([[-0.5, 0.0, 0.2, 0.0, 0.15], [-0.08, -0.45, 0.1, -0.12, 0.01],
                       [0.07, -0.03, -0.15, 0.0, -0.07]])
    y = x @ slopes.T + 0.003 * rng.normal(size=(n, 3))
    return SampleSet(t, x, y, *LATERAL)


def test_a_yaw_damper_in_the_loop_flags_the_yaw_derivatives_instead_of_reporting_them():
    flagged = {}
    for damper in (True, False):
        flight = _lateral_flight(damper)
        ols = OlsModel.fit(flight)
        model = with_uncertainty(linear_model(ols.theta[:, 1:], ols.theta[:, 0],
                                               flight.inputs, LATERAL), flight)
        flagged[damper] = Estimator(model).estimate(
            Sample(1.0, flight.inputs[100], None)).not_identifiable
    assert {'Cn/r_hat', 'Cn/rudder'} <= set(flagged[True])
    assert 'Cl/p_hat' not in flagged[True] and 'Cn/beta' not in flagged[True]
    assert flagged[False] == ()


def test_slope_disagreements_name_the_nonlinear_slope_with_both_means():
    """CL = α⁶ over uniform α on [0, 1]: the mean slope is f(1) − f(0) = 1, OLS's is 9/14.

    OLS's slope of x⁶ on U[0, 1] is Cov(x, x⁶)/Var(x) = (1/8 − 1/14)·12 = 9/14 = 0.643; the
    network's mean derivative is its own f(1) − f(0). Cm is linear and must not be named.
    """
    from dataclasses import replace as dc_replace

    from aero_sysid.identification.training import fit_model, TrainingConfig

    n = 2000
    rng = np.random.default_rng(5)
    alpha = rng.permutation(np.linspace(0.0, 1.0, n))
    q_hat, elevator = rng.uniform(-1.0, 1.0, size=(2, n))
    x = np.column_stack([alpha, q_hat, elevator])
    y = np.column_stack([alpha ** 6, 0.5 * q_hat - elevator]) + rng.normal(size=(n, 2)) * 1e-3
    # α in random order is no time series: measured by its lag-2 differences, its sample-to-
    # sample jumps would count as input noise. The inputs are exact here, and say so.
    data = SampleSet(np.arange(n) * 0.02, x, y, ('alpha', 'q_hat', 'elevator'), ('CL', 'Cm'),
                     input_noise=np.zeros(3))
    model, _ = fit_model(data, dc_replace(TrainingConfig(hidden=(24, 24), ensemble=1),
                                          max_epochs=1500, patience=None))
    found = slope_disagreements(model, data)
    assert [(d.coefficient, d.input) for d in found] == [('CL', 'alpha')]
    d = found[0]
    # OLS on the sampled grid: 9/14 up to the grid's O(1/n) and the noise's ~1e-4.
    assert d.ols == pytest.approx(9 / 14, abs=2e-3)
    # The network's f(1) − f(0): the fit's end-point errors, a few % of x⁶'s range measured.
    assert d.network == pytest.approx(1.0, abs=0.1)
    assert 'network and least squares disagree' in d.describe()
    # The disagreement is part of the σ of that derivative, and of no other: the two fits of
    # the same samples differ by |network − OLS|, so neither slope is known better than that.
    model = with_uncertainty(model, data)
    noise = NoiseModel.from_model(model)
    gap = np.zeros((2, 3))
    gap[0, 0] = abs(d.network - d.ols)
    np.testing.assert_array_equal(noise.disagreement == 0.0, gap == 0.0)
    np.testing.assert_allclose(noise.disagreement, gap, rtol=1e-12)  # the same two means
    # A noise model written before the term existed reads as no disagreement.
    old = {k: v for k, v in noise.to_dict().items() if k != 'disagreement'}
    legacy = model.with_metadata(**{METADATA_KEY: old})
    assert not NoiseModel.from_model(legacy).disagreement.any()
    _, _, _, jac_std = UncertainModel(model).evaluate(x[:10])
    _, _, _, before = UncertainModel(legacy).evaluate(x[:10])
    # Variances add: σ² = σ_before² + gap² for CL/alpha (rounding of a sum of squares, 1e-12);
    # every other slope's σ is the one it had.
    np.testing.assert_allclose(jac_std ** 2, before ** 2 + gap ** 2, rtol=1e-12)
    assert np.all(jac_std[:, 0, 0] >= gap[0, 0])
