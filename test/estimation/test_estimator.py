"""The estimate of one sample, and the ``samples`` topic array form."""

import numpy as np
import pytest

from aero_sysid.errors import CheckpointError, InvalidMessage
from aero_sysid.estimation.estimator import Estimator
from aero_sysid.messages.arrays import decode, encode, LabelledArray, rosbags_types
from aero_sysid.messages.bagio import TYPESTORE
from aero_sysid.messages.sample_arrays import sample_array, sample_from_array
from aero_sysid.sampling.samples import Sample

from model_factories import fitted_model

INPUTS = ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')
OUTPUTS = ('CL', 'CD', 'Cm')
RNG = np.random.default_rng(7)
X = np.column_stack([RNG.uniform(-0.1, 0.2, 400), RNG.uniform(-0.01, 0.01, 400),
                     RNG.uniform(18, 30, 400), RNG.uniform(-0.1, 0.1, 400),
                     RNG.uniform(0.2, 0.8, 400)])
MODEL = fitted_model(INPUTS, OUTPUTS, X, version=3)


def test_valid_estimate_is_the_model_value_and_its_finite_difference_jacobian():
    x = X[10]
    est = Estimator(MODEL).estimate(Sample(12.5, x, None))
    assert est.valid and est.reason == '' and est.model_version == 3 and est.stamp == 12.5
    assert est.coefficients == pytest.approx(MODEL.predict(x[None])[0], abs=1e-12)
    h = 1e-6 * np.maximum(1.0, np.abs(x))
    for j in range(len(x)):
        dx = np.zeros_like(x)
        dx[j] = h[j]
        fd = (MODEL.predict((x + dx)[None])[0] - MODEL.predict((x - dx)[None])[0]) / (2 * h[j])
        assert est.jacobian[:, j] == pytest.approx(fd, rel=1e-5, abs=1e-7)
    assert est.derivative_array().get('Cm', 'alpha') == est.jacobian[2, 0]
    assert est.status() == (0, 'ok', {'stamp': '12.500000000', 'valid': 'true',
                                      'model_version': '3'})


def test_outside_the_envelope_is_computed_but_flagged_with_the_input_named():
    x = X[0].copy()
    x[2] = 60.0                                         # airspeed far beyond training
    est = Estimator(MODEL).estimate(Sample(1.0, x, None))
    assert not est.valid and np.all(np.isfinite(est.coefficients))
    assert est.reason.startswith('outside the training envelope: airspeed 60 not in [')
    level, message, values = est.status()
    assert (level, message, values['valid']) == (1, est.reason, 'false')


def test_sample_inputs_in_another_order_are_reordered_for_the_model():
    order = [4, 2, 0, 1, 3]
    names = tuple(INPUTS[i] for i in order)
    reordered = Estimator(MODEL, names).estimate(Sample(0.0, X[5][order], None))
    direct = Estimator(MODEL).estimate(Sample(0.0, X[5], None))
    assert np.array_equal(reordered.coefficients, direct.coefficients)
    assert reordered.input_names == INPUTS


def test_a_model_over_other_inputs_is_refused():
    with pytest.raises(CheckpointError, match='do not match the sample inputs alpha, beta'):
        Estimator(MODEL, ('alpha', 'beta', 'airspeed', 'elevator', 'throttle'))


def test_sample_array_round_trip_through_a_message():
    x, y = X[3], np.array([0.5, 0.04, -0.01])
    msg = encode(sample_array(7.25, x, y, INPUTS, OUTPUTS), rosbags_types(TYPESTORE))
    assert msg.layout.dim[0].label == 'stamp,' + ','.join(INPUTS + OUTPUTS)
    s = sample_from_array(decode(msg))
    assert (s.input_names, s.coefficient_names) == (INPUTS, OUTPUTS)
    assert s.stamps[0] == 7.25 and np.array_equal(s.inputs[0], x)
    assert np.array_equal(s.coefficients[0], y)


@pytest.mark.parametrize('rows, values, match', [
    (('alpha', 'CL'), [0.1, 0.5], 'labelled "stamp,..."'),
    (('stamp', 'alpha'), [1.0, 0.1], 'inputs, then coefficients'),
    (('stamp', 'CL', 'alpha'), [1.0, 0.5, 0.1], 'inputs, then coefficients'),
    (('stamp', 'alpha', 'CL'), [1.0, np.nan, 0.5], 'non-finite'),
])
def test_malformed_sample_arrays_are_refused(rows, values, match):
    with pytest.raises(InvalidMessage, match=match):
        sample_from_array(LabelledArray(np.array(values), rows))
