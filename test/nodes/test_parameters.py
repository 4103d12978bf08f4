"""Node parameters: bad values refused at start-up (one line, non-zero exit) and at run time.

Start-up runs the real entry point as a child process; run-time changes go through
``Node.set_parameters`` on a node in this process, which takes the same validation path as the
parameter service. The estimator's ``model`` parameter is validated by loading the file.
"""

import math
from pathlib import Path
import subprocess

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.parameter import Parameter
import yaml

from aero_sysid.identification.checkpoint import save_model
from aero_sysid.nodes.estimator_node import EstimatorNode
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.sampler_node import SamplerNode
from aero_sysid.parameters import load_vehicle, ParameterSpec, VEHICLE_SPECS
from aero_sysid.sampling.samples import AXES, DEFAULT_COEFFICIENTS, DEFAULT_INPUTS

from model_factories import fitted_model
from ros_helpers import BIN, REPO

pytestmark = pytest.mark.ros

PARAMS = REPO / 'config' / 'rpv.yaml'


@pytest.fixture(scope='module')
def vehicle_only(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The vehicle block alone: a node section in rpv.yaml would win over ``-p``."""
    path = tmp_path_factory.mktemp('params') / 'vehicle.yaml'
    vehicle = load_vehicle(PARAMS).to_parameters()
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'vehicle': vehicle}}}))
    return path


def _start_up(exe: str, *ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / exe), '--ros-args', *ros_args], capture_output=True,
                          text=True, timeout=15)


@pytest.mark.parametrize('exe, override, expected', [
    ('sampler', 'vehicle.mass:=-1.0', 'vehicle.mass must be positive'),
    ('sampler', 'vehicle.mass:=true', 'vehicle.mass: expected a double'),
    ('sampler', 'vehicle.ixz:=5.0', 'vehicle.ixz is too large'),
    ('sampler', 'sampler.window:=4', 'sampler.window must be odd'),
    ('sampler', 'sampler.max_alpha:=4.0', 'sampler.max_alpha: must be within [0, 3.14159]'),
    ('sampler', 'sampler.inputs:=[alpha, flap]', 'sampler.inputs: unknown name(s) flap'),
    ('sampler', 'sampler.differentiator:=spline', 'sampler.differentiator: must be one of'),
])
def test_bad_value_at_start_up_is_one_line_naming_the_parameter(vehicle_only, exe, override,
                                                                 expected):
    result = _start_up(exe, '--params-file', str(vehicle_only), '-p', override)
    assert result.returncode == 1
    lines = [ln for ln in (result.stdout + result.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert expected in lines[0] and '[FATAL]' in lines[0]
    assert 'Traceback' not in result.stderr


def test_missing_vehicle_block_names_the_missing_parameters():
    result = _start_up('sampler')
    assert result.returncode == 1
    assert 'vehicle parameter(s) missing: vehicle.mass' in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def _vehicle_overrides() -> list[Parameter]:
    vehicle = load_vehicle(PARAMS)
    return [Parameter(f'vehicle.{k}', value=v) for k, v in vehicle.to_parameters().items()]


def test_descriptors_carry_type_range_and_read_only(context):
    node = rclpy.create_node('descriptor_probe', context=context,
                             parameter_overrides=_vehicle_overrides())
    specs = VEHICLE_SPECS + (
        ParameterSpec('gain', 0.5, 'a gain, 1/s', minimum=0.0, maximum=2.0),
        ParameterSpec('count', 3, 'a count', minimum=1))
    NodeParameters(node, specs)
    gain = node.describe_parameter('gain')
    assert gain.type == ParameterType.PARAMETER_DOUBLE and gain.description == 'a gain, 1/s'
    assert (gain.floating_point_range[0].from_value, gain.floating_point_range[0].to_value) \
        == (0.0, 2.0)
    assert node.describe_parameter('count').integer_range[0].from_value == 1
    assert node.describe_parameter('vehicle.mass').read_only
    assert node.get_parameter('vehicle.mass').value == 28.0
    node.destroy_node()


def test_set_parameters_refusals_name_the_parameter(context):
    node = SamplerNode(context=context, parameter_overrides=_vehicle_overrides())
    try:
        cases = {
            'sampler.min_airspeed': -1.0,       # descriptor range
            'sampler.max_gap': 0.0,             # SamplerConfig's own check (must be > 0)
            'sampler.max_alpha': math.nan,      # not finite
            'vehicle.mass': 30.0,               # read-only
            'sampler.window': 11,               # read-only
        }
        for name, value in cases.items():
            [result] = node.set_parameters([Parameter(name, value=value)])
            assert not result.successful, name
            assert name in result.reason, (name, result.reason)
        assert node.get_parameter('sampler.max_gap').value == 0.1
    finally:
        node.destroy_node()


def test_accepted_change_restarts_the_sampler_with_it(context):
    node = SamplerNode(context=context, parameter_overrides=_vehicle_overrides())
    try:
        [result] = node.set_parameters([Parameter('sampler.min_airspeed', value=12.5)])
        assert result.successful, result.reason
        assert node._input.sampler.config.min_airspeed == 12.5
    finally:
        node.destroy_node()


def test_estimator_model_parameter_loads_or_refuses_naming_it(context, tmp_path):
    x = np.random.default_rng(0).normal(size=(40, len(DEFAULT_INPUTS)))
    good, other, broken = tmp_path / 'good.pt', tmp_path / 'other.pt', tmp_path / 'broken.pt'
    save_model(fitted_model(DEFAULT_INPUTS, DEFAULT_COEFFICIENTS, x, version=7), good)
    save_model(fitted_model(DEFAULT_INPUTS, ('CL', 'CD'), x), other)
    broken.write_bytes(good.read_bytes()[:100])
    node = EstimatorNode(context=context, parameter_overrides=_vehicle_overrides())
    try:
        for path, expected in ((broken, 'truncated or damaged'),
                               (other, 'model outputs CL, CD differ from the expected CL, CD, Cm'),
                               (tmp_path / 'missing.pt', 'cannot read model checkpoint')):
            [result] = node.set_parameters([Parameter('model', value=str(path))])
            assert not result.successful and result.reason.startswith('model: ')
            assert expected in result.reason, result.reason
        assert node._estimator is None
        [result] = node.set_parameters([Parameter('model', value=str(good))])
        assert result.successful, result.reason
        assert node._estimator.model.version == 7
    finally:
        node.destroy_node()


def test_sampler_axes_chooses_the_node_s_inputs_and_coefficients(context, vehicle_only):
    overrides = _vehicle_overrides() + [Parameter('sampler.axes', value='lateral')]
    node = SamplerNode(context=context, parameter_overrides=overrides)
    try:
        config = node._input.sampler.config
        assert (config.inputs, config.coefficients) == AXES['lateral']
        assert node.describe_parameter('sampler.axes').read_only
    finally:
        node.destroy_node()
    result = _start_up('sampler', '--params-file', str(vehicle_only), '-p',
                       'sampler.axes:=vertical')
    assert result.returncode == 1 and 'sampler.axes: must be one of' in result.stderr
