"""sample_bag and read_truth on bags: a synthetic bag with exact truth, and the shipped bags."""

from pathlib import Path

import numpy as np
import pytest

from aero_sysid.errors import BagError
from aero_sysid.messages.arrays import encode, LabelledArray, rosbags_types
from aero_sysid.messages.bagio import BagWriter, TYPESTORE
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig
from aero_sysid.sampling.samples import ALL_COEFFICIENTS, CONTROL_INPUTS, KINEMATIC_INPUTS
from aero_sysid.studies.truth import read_truth

from flight_messages import AnalyticFlight, NS, TEST_VEHICLE

ALL_INPUTS = KINEMATIC_INPUTS + CONTROL_INPUTS
PERIODS = {'imu': 0.01, 'odom': 0.02, 'air_velocity': 0.04, 'controls': 0.05, 'thrust': 0.02}
OFFSETS = {'odom': 0.004, 'air_velocity': -0.013, 'controls': 0.006, 'thrust': 0.001}


def write_synthetic_bag(path, storage, periods=PERIODS, truth=True):
    """A 3 s multi-rate flight with exact truth/coefficients and truth/inputs at IMU stamps."""
    flight = AnalyticFlight()
    types = rosbags_types(TYPESTORE)
    with BagWriter(path, storage) as writer:
        for kind, t_ns, msg in flight.messages(periods, 3.0, OFFSETS):
            writer.write(kind, t_ns, msg)
            if kind == 'imu' and truth:
                x, y = flight.truth(np.array([t_ns / NS]), TEST_VEHICLE, ALL_INPUTS,
                                    ALL_COEFFICIENTS, with_thrust='thrust' in periods)
                writer.write('truth/coefficients', t_ns,
                             encode(LabelledArray(y[0], ALL_COEFFICIENTS), types))
                writer.write('truth/inputs', t_ns, encode(LabelledArray(x[0], ALL_INPUTS), types))
    return path


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_synthetic_bag_reproduces_the_exact_truth(tmp_path, storage):
    bag = write_synthetic_bag(tmp_path / 'flight', storage)
    config = SamplerConfig(inputs=ALL_INPUTS, coefficients=ALL_COEFFICIENTS,
                           differentiator='centred')
    counters = {}
    samples = sample_bag(bag, TEST_VEHICLE, config, counters=counters)
    truth = read_truth(bag, ('truth/coefficients', 'truth/inputs'))
    coefficients, inputs = truth['truth/coefficients'], truth['truth/inputs']
    index = coefficients.index_at(samples.stamps)
    assert np.all(index >= 0) and len(samples) > 280
    assert counters['accepted_thrust'] == 150 and counters['accepted_air_velocity'] == 75
    for name in ALL_COEFFICIENTS:
        err = np.abs(samples.coefficient(name) - coefficients.get(name)[index])
        assert err.max() < 5e-5, name
    # Inputs: the 25 Hz air data is interpolated linearly onto the 100 Hz IMU stamps, which errs
    # by up to Δ²/8·max|ẅ| = 0.04²/8 · 1.8 = 3.6e-4 m/s on the airspeed.
    for name in ALL_INPUTS:
        err = np.abs(samples.input(name) - inputs.get(name)[inputs.index_at(samples.stamps)])
        assert err.max() < (4e-4 if name == 'airspeed' else 1e-4), name


def test_topics_remap_and_missing_topics_are_named(tmp_path):
    bag = write_synthetic_bag(tmp_path / 'flight', 'mcap', truth=False,
                              periods={'imu': 0.01, 'odom': 0.01, 'controls': 0.01})
    samples = sample_bag(bag, TEST_VEHICLE, SamplerConfig(differentiator='centred'))
    # Odometry starts 4 ms after the first IMU stamp: that one sample cannot be aligned.
    assert samples.coefficient_names == ('CL', 'CD', 'Cm') and len(samples) == 300 - 1
    with pytest.raises(BagError, match='required topic.*imu_raw'):
        sample_bag(bag, TEST_VEHICLE, topics={'imu': 'imu_raw'})
    with pytest.raises(BagError, match='required topic.*thrust'):
        sample_bag(bag, TEST_VEHICLE, SamplerConfig(use_thrust=True))
    with pytest.raises(BagError, match='required topic.*truth/coefficients'):
        read_truth(bag)
    inputs_only = sample_bag(bag, TEST_VEHICLE, SamplerConfig(with_coefficients=False))
    assert inputs_only.coefficients.shape == (299, 0)


# The shipped bags (``aero-sysid make-bags``): the simulator's exact truth at every IMU stamp.
BAGS = Path(__file__).resolve().parents[2] / 'bags'
VEHICLE_FILE = BAGS.parent / 'config' / 'rpv.yaml'
shipped = pytest.mark.skipif(
    not all((BAGS / name / 'metadata.yaml').exists() for name in ('baseline_clean',
                                                                  'baseline_noisy')),
    reason='shipped bags not generated yet (make bags)')
LONGITUDINAL = ('CL', 'CD', 'Cm')


def errors_against_truth(bag, config):
    """Sample ``bag``; measured minus truth coefficients (N, 3) and inputs by name."""
    samples = sample_bag(bag, load_vehicle(VEHICLE_FILE), config)
    truth = read_truth(bag, ('truth/coefficients', 'truth/inputs'))
    coefficients, inputs = truth['truth/coefficients'], truth['truth/inputs']
    index = coefficients.index_at(samples.stamps)
    assert np.all(index >= 0), 'a sample stamp has no truth row'
    assert np.array_equal(inputs.index_at(samples.stamps), index)
    errors = {name: samples.coefficient(name) - coefficients.get(name)[index]
              for name in samples.coefficient_names}
    errors.update({name: samples.input(name) - inputs.get(name)[index]
                   for name in samples.input_names})
    scale = {name: np.std(coefficients.get(name)[index]) for name in samples.coefficient_names}
    return errors, scale, len(samples)


@shipped
def test_clean_baseline_reproduces_the_truth():
    # Exact inverse kinematics on noise-free data: what is left is the centred differentiator's
    # truncation error (Cm, from q̇) and interpolating the 50 Hz streams onto the 100 Hz IMU
    # stamps (cubic here: linear errs by up to 2e-4 rad in alpha on this flight).
    config = SamplerConfig(inputs=('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle'),
                           differentiator='centred', interpolation='cubic')
    errors, _, n = errors_against_truth(BAGS / 'baseline_clean', config)
    assert n > 4500
    for name in LONGITUDINAL:
        assert np.abs(errors[name]).max() < 1e-3, name
    for name in ('alpha', 'q_hat', 'airspeed'):
        assert np.abs(errors[name]).max() < 1e-4, name


@shipped
def test_noisy_baseline_nrms_causal_and_centred(capsys):
    nrms = {}
    for mode in ('causal', 'centred'):
        errors, scale, _ = errors_against_truth(BAGS / 'baseline_noisy',
                                                SamplerConfig(differentiator=mode))
        nrms[mode] = {name: float(np.sqrt(np.mean(errors[name] ** 2)) / scale[name])
                      for name in LONGITUDINAL}
    with capsys.disabled():
        for mode, row in nrms.items():
            print(f'\n[baseline_noisy] NRMS measured vs truth, {mode}: '
                  + ', '.join(f'{name} {value:.3f}' for name, value in row.items()))
    # CL and CD come from the accelerometer alone (the same in both modes but for the causal
    # warm-up samples); CD's NRMS is large because its variation over the flight is comparable
    # to the accelerometer noise and bias. Cm needs q̇: the causal end-point fit is the noisier.
    assert nrms['causal']['CL'] == pytest.approx(nrms['centred']['CL'], abs=0.005)
    assert nrms['centred']['CL'] < 0.1 and nrms['centred']['Cm'] < 0.15
    assert nrms['centred']['Cm'] < nrms['causal']['Cm'] < 0.5
