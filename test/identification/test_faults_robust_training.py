"""A poisoned-but-finite IMU stream barely moves the identified derivatives (issue 7, case 16).

The shipped noisy baseline flight is sampled four times in one pass over the bag: clean; with
10 accelerometer spikes of 50 σ (2.5 m/s², σ = the simulator's 0.05 m/s² accelerometer noise);
and with 10 glitches of 1000 m/s² (about 100 g, beyond any airframe's load factor) with and
without the sampler's ``max_specific_force`` gate (20 g). Each set trains the same seeded
network (plain MSE, OLS guard on). The derivatives CL_α and Cm_α at the validation flight's
median state must stay within TOLERANCE of the clean fit's:

- 50 σ spikes: within tolerance with no gate at all (measured ΔCL_α 0.005 /rad, ΔCm_α < 1e-4:
  ten samples of 5000 carry too little weight in a least-squares fit to matter);
- 100 g glitches without the gate: far outside (measured ΔCL_α +1.9 /rad, +38 %), so the
  mechanism matters; with the gate they are dropped and counted, and ΔCL_α is 1e-4.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch

from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.messages.bagio import read_messages
from aero_sysid.parameters import (
    node_values,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag, SamplerConfig
from aero_sysid.sampling.samples import SampleSet

from ros_helpers import REPO

BAGS = REPO / 'bags'
TOLERANCE = {'CL': 0.02, 'Cm': 0.005}        # 1/rad: 0.4 % of CL_α, 0.7 % of Cm_α
SIGMA_ACCEL = 0.05                           # m/s², NoiseLevels.accel of the noisy bags
TRAINING = TrainingConfig(hidden=(16, 16), ensemble=1, max_epochs=600, patience=100, seed=1)
STATE = ('imu', 'odom', 'controls', 'thrust')


def _sample_variants(config: SamplerConfig, variants: dict) -> tuple[dict, dict]:
    """Sample the baseline once per variant, in one pass over the bag.

    ``variants``: name -> (accelerometer z offsets (m/s²) by IMU index, gate m/s²). Returns the
    sample sets and each sampler's counters, by name.
    """
    values = node_values(REPO / 'config' / 'rpv.yaml', 'sampler',
                                   VEHICLE_SPECS + SAMPLER_SPECS)
    vehicle = vehicle_from(values)
    samplers = {name: CoefficientSampler(vehicle, replace(config, max_specific_force=gate))
                for name, (_, gate) in variants.items()}
    out: dict[str, list] = {name: [] for name in variants}
    index = 0
    for topic, _, msg in read_messages(BAGS / 'baseline_noisy', topics=list(STATE)):
        z = msg.linear_acceleration.z if topic == 'imu' else None
        for name, sampler in samplers.items():
            if z is not None:       # the sampler copies the values, so the message is reused
                msg.linear_acceleration.z = z + variants[name][0].get(index, 0.0)
            out[name] += sampler.add(topic, msg)
        index += topic == 'imu'
    sets = {}
    for name, sampler in samplers.items():
        s = out[name] + sampler.flush()
        sets[name] = SampleSet(np.array([x.stamp for x in s]), np.stack([x.inputs for x in s]),
                               np.stack([x.coefficients for x in s]), sampler.input_names,
                               sampler.coefficient_names)
    return sets, {name: dict(s.counters) for name, s in samplers.items()}


@pytest.fixture(scope='module')
def derivatives() -> tuple[dict, dict]:
    torch.set_num_threads(1)
    values = node_values(REPO / 'config' / 'rpv.yaml', 'sampler',
                                   VEHICLE_SPECS + SAMPLER_SPECS)
    config = replace(sampler_config_from(values), use_thrust=True, use_air_velocity=False)
    n_imu = sum(1 for _ in read_messages(BAGS / 'baseline_noisy', topics=['imu']))
    rng = np.random.default_rng(16)
    where = rng.choice(np.arange(100, n_imu - 100), 10, replace=False)
    signs = rng.choice([-1.0, 1.0], 10)
    spikes = {int(i): 50 * SIGMA_ACCEL * s for i, s in zip(where, signs)}
    glitches = {int(i): 1000.0 * s for i, s in zip(where, signs)}
    gate = config.max_specific_force
    sets, counters = _sample_variants(config, {
        'clean': ({}, gate), 'spikes': (spikes, 1e9), 'glitches': (glitches, 1e9),
        'glitches, gated': (glitches, gate)})
    validation = sample_bag(BAGS / 'validation_noisy', vehicle_from(values),
                            replace(config, with_coefficients=False))
    median = np.median(validation.inputs, axis=0)
    alpha = validation.input_names.index('alpha')
    result = {}
    for name, samples in sets.items():
        model, _ = fit_model(samples, TRAINING)
        jacobian = model.evaluate(median[None])[1][0]          # (n_out, n_in)
        result[name] = {c: jacobian[model.output_names.index(c), alpha] for c in TOLERANCE}
    return result, counters


def _change(derivatives: dict, name: str) -> dict:
    return {c: abs(derivatives[name][c] - derivatives['clean'][c]) for c in TOLERANCE}


def test_fifty_sigma_spikes_stay_within_tolerance_without_any_gate(derivatives):
    result, counters = derivatives
    assert 4.5 < result['clean']['CL'] < 5.5 and -1.0 < result['clean']['Cm'] < -0.4
    assert counters['spikes'].get('specific_force_limit', 0) == 0    # all 10 spikes used
    change = _change(result, 'spikes')
    assert all(change[c] < TOLERANCE[c] for c in TOLERANCE), change


def test_glitches_move_the_derivatives_unless_gated(derivatives):
    result, counters = derivatives
    ungated = _change(result, 'glitches')
    assert ungated['CL'] > 10 * TOLERANCE['CL'], ungated     # the mechanism matters
    gated = _change(result, 'glitches, gated')
    assert counters['glitches, gated']['specific_force_limit'] == 10
    assert all(gated[c] < TOLERANCE[c] for c in TOLERANCE), gated
