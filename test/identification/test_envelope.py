"""The training envelope: ranges, unseen input combinations, serialisation."""

import json

import numpy as np
import pytest

from aero_sysid.identification.envelope import Envelope

NAMES = ('alpha', 'airspeed', 'elevator')


@pytest.fixture(scope='module')
def data():
    """High alpha only at low airspeed, as in real flight; elevator independent."""
    rng = np.random.default_rng(0)
    v = rng.uniform(18.0, 32.0, 5000)
    alpha = 0.25 - 0.012 * (v - 18.0) + rng.uniform(-0.02, 0.02, 5000)
    return np.column_stack([alpha, v, rng.uniform(-0.1, 0.1, 5000)])


@pytest.fixture(scope='module')
def envelope(data):
    return Envelope.from_inputs(data, NAMES)


def test_training_samples_are_inside(envelope, data):
    assert envelope.contains(data).all()
    assert envelope.contains(data[0]) is True


def test_out_of_range_inputs_are_flagged(envelope, data):
    x = data[:3].copy()
    x[0, 1] = 40.0                                # airspeed beyond the flown maximum
    x[1, 2] = -0.2
    np.testing.assert_array_equal(envelope.contains(x), [False, False, True])
    assert 'airspeed' in envelope.outside(x[0])
    # The margin: 5 % of the span beyond the extremes is still inside.
    edge = data[np.argmax(data[:, 1])].copy()
    edge[1] += 0.04 * (data[:, 1].max() - data[:, 1].min())
    assert envelope.contains(edge)


def test_unseen_combination_inside_every_range_is_flagged(envelope):
    # alpha 0.22 and 31 m/s are each inside their ranges, but never together.
    x = np.array([0.22, 31.0, 0.0])
    assert np.all((x >= envelope.lower) & (x <= envelope.upper))
    assert not envelope.contains(x)
    assert envelope.outside(x) == ('alpha×airspeed',)
    assert envelope.contains(np.array([0.22, 19.0, 0.0]))


def test_non_finite_samples_are_outside(envelope, data):
    x = data[:2].copy()
    x[0, 0] = np.nan
    np.testing.assert_array_equal(envelope.contains(x), [False, True])


def test_json_round_trip(envelope, data):
    d = json.loads(json.dumps(envelope.to_dict()))
    again = Envelope.from_dict(d)
    probe = data + np.random.default_rng(1).normal(size=data.shape) * [0.03, 3.0, 0.03]
    np.testing.assert_array_equal(again.contains(probe), envelope.contains(probe))
    assert 0.2 < envelope.contains(probe).mean() < 0.95  # the probe straddles the boundary
    with pytest.raises(ValueError, match='malformed envelope'):
        Envelope.from_dict({**d, 'lower': d['lower'][:2]})
    with pytest.raises(ValueError, match='malformed envelope'):
        Envelope.from_dict({k: v for k, v in d.items() if k != 'bins'})


def test_single_input_envelope_sees_gaps():
    alpha = np.concatenate([np.linspace(0.0, 0.1, 50), np.linspace(0.3, 0.4, 50)])
    env = Envelope.from_inputs(alpha[:, None], ('alpha',), bins=20)
    np.testing.assert_array_equal(env.contains(np.array([[0.05], [0.2], [0.35], [0.5]])),
                                  [True, False, True, False])
    assert env.outside(np.array([0.2])) == ('alpha',)


def test_constant_input_allows_only_its_value():
    x = np.column_stack([np.linspace(0, 1, 20), np.full(20, 0.6)])
    env = Envelope.from_inputs(x, ('alpha', 'throttle'))
    assert env.contains(np.array([0.5, 0.6]))
    assert not env.contains(np.array([0.5, 0.7]))


def test_bad_arguments():
    with pytest.raises(ValueError, match='inputs must be'):
        Envelope.from_inputs(np.zeros((3, 2)), NAMES)
    with pytest.raises(ValueError, match='no finite'):
        Envelope.from_inputs(np.full((3, 3), np.nan), NAMES)
    env = Envelope.from_inputs(np.zeros((3, 3)) + [0, 1, 2], NAMES)
    with pytest.raises(ValueError, match='expected 3 inputs'):
        env.contains(np.zeros(2))


def test_single_sample_decision_equals_batched_on_bin_edges(envelope, data):
    """The one-sample path decides exactly as the batched one, bin boundaries included."""
    rng = np.random.default_rng(2)
    lo, hi, bins = envelope.lower, envelope.upper, envelope.bins
    edges = lo + (hi - lo) * (np.arange(bins + 1) / bins)[:, None]      # (bins + 1, 3)
    edges = np.concatenate([edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)])
    probe = lo + (hi - lo) * rng.uniform(-0.05, 1.05, size=(3000, 3))
    pick = edges[rng.integers(0, len(edges), size=probe.shape), np.arange(3)]
    probe = np.where(rng.random(probe.shape) < 0.5, pick, probe)
    probe[:30, 0] = np.nan
    probe[30:40, 1] = np.inf
    probe = np.concatenate([probe, data[:200]])
    batched = envelope.contains(probe)
    assert 0.2 < batched.mean() < 0.9
    single = [envelope.contains(row) for row in probe]
    assert all(type(s) is bool for s in single)
    np.testing.assert_array_equal(single, batched)
    assert envelope.contains(list(data[0])) is True
