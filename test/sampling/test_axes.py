"""Axis sets: ``sampler.axes`` chooses the model's inputs and coefficients in one place."""

from pathlib import Path

import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.parameters import (
    node_values,
    resolve_axes,
    sampler_config_from,
    SAMPLER_SPECS,
    with_model_names,
)
from aero_sysid.sampling.samples import (
    ALL_COEFFICIENTS,
    AXES,
    CONTROL_INPUTS,
    DEFAULT_COEFFICIENTS,
    DEFAULT_INPUTS,
    KINEMATIC_INPUTS,
)

VEHICLE = """/**:
  ros__parameters:
    vehicle: {mass: 28.0, ixx: 2.6, iyy: 4.1, izz: 6.3, ixz: 0.15, wing_area: 1.8, chord: 0.48,
              span: 3.8}
"""


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'p.yaml'
    path.write_text(VEHICLE + text)
    return path


def test_the_axis_sets_are_the_documented_ones():
    assert AXES['longitudinal'] == (DEFAULT_INPUTS, DEFAULT_COEFFICIENTS)
    inputs, outputs = AXES['lateral']
    assert set(inputs) == {'alpha', 'beta', 'p_hat', 'r_hat', 'airspeed', 'aileron', 'rudder'}
    assert outputs == ('CY', 'Cl', 'Cn')
    inputs, outputs = AXES['full']
    assert set(inputs) == set(KINEMATIC_INPUTS + CONTROL_INPUTS) - {'alpha_dot_hat'}
    assert outputs == ALL_COEFFICIENTS


def test_sampler_axes_overrides_the_names_and_empty_keeps_them(tmp_path):
    lateral = _file(tmp_path, '    sampler: {axes: lateral, inputs: [alpha], '
                    'coefficients: [CL]}\n')
    config = sampler_config_from(node_values(lateral, 'estimator', SAMPLER_SPECS))
    assert (config.inputs, config.coefficients) == AXES['lateral']
    kept = _file(tmp_path, "    sampler: {axes: '', inputs: [alpha, beta], coefficients: [Cn]}\n")
    config = sampler_config_from(node_values(kept, 'estimator', SAMPLER_SPECS))
    assert (config.inputs, config.coefficients) == (('alpha', 'beta'), ('Cn',))


def test_an_unknown_axis_set_names_the_parameter(tmp_path):
    bad = _file(tmp_path, '    sampler: {axes: vertical}\n')
    with pytest.raises(ConfigError, match=r'sampler\.axes: must be one of .*vertical'):
        node_values(bad, 'estimator', SAMPLER_SPECS)
    with pytest.raises(ConfigError, match=r'sampler\.axes: must be one of'):
        resolve_axes({'sampler.axes': 'vertical'})


def test_the_model_names_fill_only_what_the_file_does_not_state(tmp_path):
    model = AXES['lateral']
    silent = _file(tmp_path, '')
    values = with_model_names(node_values(silent, 'estimator', SAMPLER_SPECS), silent,
                              'estimator', *model)
    assert (tuple(values['sampler.inputs']), tuple(values['sampler.coefficients'])) == model
    stated = _file(tmp_path, '    sampler: {coefficients: [Cl]}\n')
    values = with_model_names(node_values(stated, 'estimator', SAMPLER_SPECS), stated,
                              'estimator', *model)
    assert (tuple(values['sampler.inputs']), values['sampler.coefficients']) == (model[0], ['Cl'])
    full = _file(tmp_path, '    sampler: {axes: full}\n')
    values = with_model_names(node_values(full, 'estimator', SAMPLER_SPECS), full,
                              'estimator', *model)
    assert tuple(values['sampler.inputs']) == AXES['full'][0]
