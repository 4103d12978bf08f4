"""Training: determinism, early stopping, never losing to OLS, robustness, on-line coverage."""

from dataclasses import replace

import numpy as np
import pytest

from aero_sysid.errors import AeroSysidError, CheckpointError, ConfigError
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.checkpoint import model_to_bytes
from aero_sysid.identification.model import AeroModel, ModelConfig, Standardiser
from aero_sysid.identification.training import (
    correlation_length,
    fit_model,
    IncrementalTrainer,
    stable_validation_split,
    TrainingConfig,
    validation_split,
)
from aero_sysid.sampling.samples import SampleSet

NAMES = ('alpha', 'q_hat', 'elevator')
COEFS = ('CL', 'Cm')
DT = 0.02
FAST = TrainingConfig(hidden=(24, 24), max_epochs=600, patience=100, ensemble=3)


def smooth(rng, n, tau, lo, hi):
    """Filtered noise squashed into [lo, hi]: manoeuvre-like, correlated over ``tau`` s."""
    a = np.exp(-DT / tau)
    e = rng.normal(size=n + 300) * np.sqrt(1 - a * a)
    x = np.zeros(n + 300)
    for i in range(1, n + 300):
        x[i] = a * x[i - 1] + e[i]
    return lo + (hi - lo) * (np.tanh(x[300:] / 1.5) + 1) / 2


def truth(x):
    """CL with a smooth stall (nonlinear); Cm exactly linear."""
    alpha, q_hat, elevator = x.T
    stall = 0.03 * np.logaddexp(0.0, (alpha - 0.15) / 0.03)
    cl = 0.3 + 5.0 * alpha - 6.0 * stall + 4.0 * q_hat + 0.4 * elevator
    cm = 0.05 - 0.9 * alpha - 12.0 * q_hat - 1.1 * elevator
    return np.column_stack([cl, cm])


def truth_jacobian(x):
    alpha = x[:, 0]
    sig = 1.0 / (1.0 + np.exp(-(alpha - 0.15) / 0.03))
    jac = np.zeros((len(x), 2, 3))
    jac[:, 0] = [5.0, 4.0, 0.4]
    jac[:, 0, 0] -= 6.0 * sig
    jac[:, 1] = [-0.9, -12.0, -1.1]
    return jac


def flight(seed, n=1500, noise=(0.02, 0.02), spikes=0.0):
    """Time-ordered samples with white + turbulence-coloured label noise."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([smooth(rng, n, 1.5, -0.04, 0.24), smooth(rng, n, 0.3, -0.005, 0.005),
                         smooth(rng, n, 0.8, -0.12, 0.08)])
    sigma = np.array(noise)
    y = truth(x) + rng.normal(size=(n, 2)) * sigma
    y += 1.5 * np.outer(smooth(rng, n, 0.5, -1, 1), sigma)      # turbulence
    if spikes:
        hit = rng.random(n) < spikes
        y[hit] += rng.choice([-50.0, 50.0], size=(hit.sum(), 2)) * sigma
    return SampleSet(np.arange(n) * DT, x, y, NAMES, COEFS)


@pytest.fixture(scope='module')
def test_inputs():
    return flight(99, n=3000).inputs


def rms(a, axis=0):
    return np.sqrt(np.mean(a ** 2, axis=axis))


def test_training_is_deterministic_for_a_seed():
    data = flight(1, n=600)
    cfg = replace(FAST, max_epochs=60)
    a, ra = fit_model(data, cfg)
    b, rb = fit_model(data, cfg)
    assert model_to_bytes(a) == model_to_bytes(b)
    assert ra.train_loss == rb.train_loss
    c, _ = fit_model(data, replace(cfg, seed=1))
    assert not np.array_equal(c.predict(data.inputs), a.predict(data.inputs))


def test_early_stopping_keeps_the_best_validation_epoch():
    data = flight(2, n=800, noise=(0.1, 0.1))                  # noisy: overfits soon
    cfg = TrainingConfig(hidden=(48, 48), ensemble=1, max_epochs=3000, patience=40,
                         weight_decay=0.0, guard_ols=False)
    epochs = []
    _, report = fit_model(data, cfg, progress=lambda e, t, v: epochs.append(e))
    assert report.stopped_early and report.epochs < 3000
    assert epochs == list(range(1, report.epochs + 1))
    assert report.epochs - report.best_epoch == 40
    assert report.val_loss[report.best_epoch - 1] == min(report.val_loss)
    assert len(report.train_loss) == report.epochs


def test_network_beats_ols_where_nonlinear_and_matches_it_where_linear(test_inputs):
    """The "never lose to OLS" requirement: CL has a stall, Cm is exactly linear."""
    ratios, slope_ratios = [], []
    for seed in (3, 4):
        data = flight(seed)
        model, report = fit_model(data, FAST)
        ols = OlsModel.fit(data)
        y, jac = model.evaluate(test_inputs)
        err = rms(y - truth(test_inputs))
        err_ols = rms(ols.predict(test_inputs) - truth(test_inputs))
        ratios.append(err / err_ols)
        slope_err = rms(jac[:, 0, 0] - truth_jacobian(test_inputs)[:, 0, 0])
        slope_ols = rms(ols.jacobian(test_inputs)[:, 0, 0] - truth_jacobian(test_inputs)[:, 0, 0])
        slope_ratios.append(slope_err / slope_ols)
        assert 'CL' not in report.fallback_outputs
    ratios = np.array(ratios)
    assert np.all(ratios[:, 0] < 0.5)              # CL: the stall is learned
    assert np.all(np.array(slope_ratios) < 0.5)    # and so is CL_alpha
    assert np.all(ratios[:, 1] <= 1.1)             # Cm: no worse than OLS


def test_huber_loss_resists_spikes(test_inputs):
    data = flight(6, spikes=0.02)                  # 2 % of labels off by 50 σ
    errors = {}
    for loss in ('mse', 'huber'):
        cfg = replace(FAST, loss=loss, guard_ols=False, weight_decay=1e-4)
        model, _ = fit_model(data, cfg)
        errors[loss] = rms(model.predict(test_inputs) - truth(test_inputs))
    assert np.all(errors['huber'] < 0.6 * errors['mse'])    # measured: 0.33, 0.23


def test_non_finite_rows_are_dropped_and_too_few_refused():
    data = flight(6, n=300)
    y = data.coefficients.copy()
    y[::3, 0] = np.nan
    cfg = replace(FAST, max_epochs=5)
    _, report = fit_model(replace(data, coefficients=y), cfg)
    assert report.n_samples == 200 and report.n_train + report.n_val <= 200
    with pytest.raises(AeroSysidError, match='at least 6 finite samples'):
        fit_model(data.subset(np.arange(5)), cfg)


def test_validation_split_uses_contiguous_blocks():
    train, val = validation_split(1000, 0.2, 4)
    assert len(val) == 200 and len(train) == 800
    runs = np.flatnonzero(np.diff(val) > 1)
    assert len(runs) + 1 == 4                                 # four contiguous blocks
    assert val.min() > 0 and val.max() < 999                  # spread, not at the ends
    assert np.intersect1d(train, val).size == 0
    assert len(validation_split(1000, 0.0, 4)[1]) == 0
    # A gap: nothing within 10 samples of a validation block is trained on.
    train, val = validation_split(1000, 0.2, 4, gap=10)
    assert len(val) == 200 and len(train) == 800 - 4 * 20
    assert np.abs(train[:, None] - val[None, :]).min() == 11


def test_stable_split_never_moves_a_sample_between_training_and_validation():
    seq = np.arange(3000)
    t1, v1 = stable_validation_split(seq[:1200], 0.2, 100, gap=10)
    t2, v2 = stable_validation_split(seq, 0.2, 100, gap=10)
    assert set(v1) == set(v2[v2 < 1200]) and set(t1) <= set(t2)
    assert len(v2) == 600 and np.abs(t2[:, None] - v2[None, :]).min() == 11
    kept = seq[::3]                                       # a thinned buffer: same labels
    tk, vk = stable_validation_split(kept, 0.2, 100, gap=10)
    assert set(kept[vk]) == set(kept) & set(v2)


def test_correlation_length_of_white_and_coloured_noise():
    rng = np.random.default_rng(0)
    assert np.all(correlation_length(rng.normal(size=(4000, 2))) <= 3)
    phi = 0.95
    e = rng.normal(size=20000)
    ar = np.zeros(20000)
    for i in range(1, 20000):
        ar[i] = phi * ar[i - 1] + e[i]
    # ρ(k) = φ^k falls below 2/√N = 0.014 at k ≈ ln(0.014)/ln(0.95) ≈ 83.
    lags = correlation_length(np.column_stack([ar, e]))
    assert 60 <= lags[0] <= 110 and lags[1] <= 3


@pytest.mark.parametrize('field,value', [('hidden', ()), ('hidden', (8, 0)),
                                         ('activation', 'relu'), ('learning_rate', 0.0),
                                         ('weight_decay', -1.0), ('ensemble', 0),
                                         ('validation_fraction', 0.9), ('patience', 0),
                                         ('loss', 'l1'), ('batch_size', 0),
                                         ('huber_delta', float('inf'))])
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f'training.{field}'):
        TrainingConfig(**{field: value})


def test_config_from_mapping():
    cfg = TrainingConfig.from_mapping({'hidden': [16, 8], 'ensemble': 2})
    assert cfg.hidden == (16, 8) and cfg.ensemble == 2
    with pytest.raises(ConfigError, match='unknown training parameter.*hiden'):
        TrainingConfig.from_mapping({'hiden': [16]})


def test_minibatch_training_runs():
    data = flight(7, n=500)
    model, report = fit_model(data, replace(FAST, batch_size=64, max_epochs=20))
    assert report.epochs == 20 and np.all(np.isfinite(model.predict(data.inputs)))


def test_rescaled_state_is_the_same_function():
    data = flight(8, n=400)
    model, _ = fit_model(data, replace(FAST, max_epochs=30))
    new_in = Standardiser(np.array([0.2, 0.001, 0.05]), np.array([0.3, 0.01, 0.2]))
    new_out = Standardiser(np.array([1.0, -0.1]), np.array([2.0, 0.5]))
    cfg = replace(model.config, input_scaler=new_in, output_scaler=new_out)
    moved = AeroModel(cfg, model.rescaled_state(new_in, new_out))
    x = flight(9, n=50).inputs
    for a, b in zip(moved.evaluate(x), model.evaluate(x)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


def test_a_linear_shift_moves_every_slope_by_it_and_keeps_the_centre():
    # With three members and non-trivial scalers: the Jacobian moves by the shift exactly, the
    # coefficients at the centre do not move, and OLS's shift is the same function (rounding
    # of a few float64 operations on O(1) values: 1e-10).
    model, _ = fit_model(flight(8, n=400), replace(FAST, max_epochs=30, ensemble=3))
    shift = np.array([[0.4, -2.0, 0.1], [0.0, 3.0, -0.5]])
    centre = np.array([0.1, 0.002, -0.02])
    moved = model.with_linear_shift(shift, centre)
    x = flight(9, n=50).inputs
    (y0, j0), (y1, j1) = model.evaluate(x), moved.evaluate(x)
    np.testing.assert_allclose(j1 - j0, np.broadcast_to(shift, j0.shape), rtol=1e-10,
                               atol=1e-10)
    np.testing.assert_allclose(y1 - y0, (x - centre) @ shift.T, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(moved.predict(centre[None]), model.predict(centre[None]),
                               rtol=1e-10, atol=1e-12)
    ols = OlsModel.fit(flight(8, n=400))
    np.testing.assert_allclose(ols.shifted(shift, centre).predict(x) - ols.predict(x),
                               (x - centre) @ shift.T, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match='shift must be'):
        model.with_linear_shift(shift[:, :2], centre)


def long_flight(n=40000, early=4000, seed=10):
    """An early excursion to high alpha and negative elevator, then a long cruise."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([smooth(rng, n, 1.5, 0.02, 0.08), smooth(rng, n, 0.3, -0.002, 0.002),
                         smooth(rng, n, 0.8, -0.03, 0.01)])
    x[:early, 0] += 0.15                                      # the excursion
    x[:early, 2] -= 0.08
    return SampleSet(np.arange(n) * DT, x, truth(x), NAMES, COEFS)


def test_incremental_buffer_keeps_early_envelope():
    data = long_flight()
    trainer = IncrementalTrainer(FAST, NAMES, COEFS, buffer_size=3000)
    for start in range(0, len(data), 50):                     # 1 s chunks, like the node
        trainer.add(data.subset(np.arange(start, min(start + 50, len(data)))))
        assert len(trainer.buffer) <= 3000
    kept = trainer.samples()
    early = kept.stamps < 4000 * DT
    # A FIFO of 3000 would hold only the last 60 s of cruise; coverage keeps the excursion.
    assert early.sum() >= 300
    assert kept.input('alpha').max() > 0.2
    assert (kept.stamps > kept.stamps.max() - 10).sum() > 100  # and recent data too


def test_incremental_updates_warm_start_and_count_versions():
    data = flight(11, n=2400)
    trainer = IncrementalTrainer(replace(FAST, max_epochs=300), NAMES, COEFS, buffer_size=5000)
    assert not trainer.ready(500) and trainer.update(1.0) is None
    trainer.add(data.subset(np.arange(800)))
    assert trainer.ready(500)
    first = trainer.update(5.0)
    assert first is not None and first.version == 1 and trainer.model is first
    trainer.add(data.subset(np.arange(800, 2400)))
    second = trainer.update(5.0)
    current = trainer.model
    assert current is not None and current.version == (2 if second is not None else 1)
    err = rms(current.predict(data.inputs) - truth(data.inputs))
    err_ols = rms(OlsModel.fit(data).predict(data.inputs) - truth(data.inputs))
    assert err[0] < 0.5 * err_ols[0] and err[1] <= 1.001 * err_ols[1]


def test_incremental_trainer_resumes_from_a_model():
    data = flight(12, n=600)
    cfg = replace(FAST, max_epochs=20)
    model, _ = fit_model(data, cfg)
    trainer = IncrementalTrainer(cfg, NAMES, COEFS)
    trainer.load(model.with_version(41))
    trainer.add(data)
    updated = trainer.update(2.0)
    assert updated is None or updated.version == 42
    with pytest.raises(CheckpointError, match='architecture'):
        IncrementalTrainer(replace(cfg, hidden=(8,)), NAMES, COEFS).load(model)
    with pytest.raises(CheckpointError, match='expects'):
        IncrementalTrainer(cfg, ('alpha', 'q_hat', 'rudder'), COEFS).load(model)


def test_model_config_rejects_mismatched_envelope():
    model, _ = fit_model(flight(13, n=100), replace(FAST, max_epochs=2))
    d = model.config.to_dict()
    d['envelope']['names'] = ['a', 'b', 'c']
    with pytest.raises(ValueError, match='envelope'):
        ModelConfig.from_dict(d)


def test_the_online_trainer_never_refits_or_polishes_however_it_is_configured():
    # Validation samples must stay unseen by every warm start: refit stays False, even when a
    # new config (a run-time parameter change) asks for it.
    trainer = IncrementalTrainer(replace(FAST, refit=True), NAMES, COEFS)
    assert trainer.config.refit is False
    trainer.config = replace(FAST, refit=True, learning_rate=0.5)
    assert trainer.config.refit is False and trainer.config.learning_rate == 0.5
    with pytest.raises(ConfigError, match='training.lbfgs_polish: the on-line trainer'):
        trainer.config = replace(FAST, lbfgs_polish=5)
    assert trainer.config.lbfgs_polish == 0


def test_an_online_model_gets_the_noise_model_the_trainer_node_attaches():
    from aero_sysid.identification.uncertainty import UncertainModel, with_uncertainty

    data = flight(13, n=900)
    trainer = IncrementalTrainer(replace(FAST, max_epochs=100), NAMES, COEFS)
    trainer.add(data)
    model = trainer.update(5.0)
    assert model is not None
    uncertain = UncertainModel(with_uncertainty(model, trainer.samples()))
    assert uncertain.noise is not None


def test_inputs_outside_the_mlp_keep_one_slope_and_it_is_the_true_one(test_inputs):
    """``mlp_inputs``: elevator enters linearly, so CL_δe is one number, unbiased by the stall.

    The flight moves the elevator with α (trim-like, correlation about −0.9), so a least-squares
    line through the stalled CL blames part of the stall on the elevator; the network learns
    the stall from α alone and the elevator slope comes out right.
    """
    rng = np.random.default_rng(7)
    n = 3000
    alpha = smooth(rng, n, 1.5, -0.04, 0.24)
    elevator = -0.5 * alpha + smooth(rng, n, 0.4, -0.03, 0.03)
    x = np.column_stack([alpha, smooth(rng, n, 0.3, -0.005, 0.005), elevator])
    y = truth(x) + rng.normal(size=(n, 2)) * 0.01
    data = SampleSet(np.arange(n) * DT, x, y, NAMES, COEFS)
    cfg = replace(FAST, mlp_inputs=('alpha', 'q_hat', 'beta'))
    model, report = fit_model(data, cfg)
    assert 'CL' not in report.fallback_outputs
    assert not model.state_dict()['weights.0'][:, :, 2].any()
    _, jac = model.evaluate(test_inputs)
    cl_de = jac[:, 0, 2]
    # One slope: the MLP contributes exactly zero, the linear path's sum is the same number on
    # every sample up to float64 rounding of the standardisation (~1e-15 relative).
    assert np.ptp(cl_de) <= 1e-12 * abs(cl_de[0])
    ols = OlsModel.fit(data)
    ols_error = abs(ols.theta[0, 3] - 0.4)
    # Measured: network 0.380 against OLS 0.455 (the stall's bias), error ratio 0.36; the bound
    # 0.5 leaves room for the label noise, which moves a slope by ~0.01 at this elevator spread.
    # (With every input in the MLP, CL_δe wanders by 0.55 from sample to sample.)
    assert abs(cl_de[0] - 0.4) < 0.5 * ols_error
    slope_err = rms(jac[:, 0, 0] - truth_jacobian(test_inputs)[:, 0, 0])
    slope_ols = rms(ols.jacobian(test_inputs)[:, 0, 0] - truth_jacobian(test_inputs)[:, 0, 0])
    assert slope_err < 0.5 * slope_ols                      # the stall is still learned


def test_mlp_inputs_must_be_names():
    with pytest.raises(ConfigError, match='training.mlp_inputs'):
        TrainingConfig(mlp_inputs='alpha')
    assert TrainingConfig.from_mapping({'mlp_inputs': ['alpha']}).mlp_inputs == ('alpha',)


def test_the_trainer_parameter_mlp_inputs(tmp_path):
    from aero_sysid.identification.training_parameters import training_config_from, TRAINING_SPECS
    from aero_sysid.parameters import node_values

    def config(text):
        path = tmp_path / 'p.yaml'
        path.write_text('/**:\n  ros__parameters:\n' + text)
        return training_config_from(node_values(path, 'trainer', TRAINING_SPECS))

    assert config('    seed: 0\n').mlp_inputs is None                 # default: every input
    assert config('    training:\n      mlp_inputs: [alpha, beta]\n').mlp_inputs == ('alpha',
                                                                                    'beta')
    with pytest.raises(ConfigError, match='training.mlp_inputs: unknown name.*alpah'):
        config('    training:\n      mlp_inputs: [alpah]\n')
