"""The estimator's ``model`` parameter: a file that cannot be read at once is refused, unread.

A FIFO (which blocked the parameter callback, and with it every estimate, before the fix) or a
device (/dev/zero filled memory) is refused with the reason; the node keeps its state and takes
a good checkpoint next.
"""

import os
import threading

import numpy as np
import pytest
from rclpy.parameter import Parameter

from aero_sysid.identification.checkpoint import save_model
from aero_sysid.nodes.estimator_node import EstimatorNode
from aero_sysid.parameters import load_vehicle

from model_factories import fitted_model
from ros_helpers import REPO

pytestmark = pytest.mark.ros

VEHICLE = load_vehicle(REPO / 'config' / 'rpv.yaml')
INPUTS = ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')


def test_a_model_parameter_naming_a_fifo_or_a_device_is_refused_at_once(context, tmp_path):
    fifo = tmp_path / 'fifo'
    os.mkfifo(fifo)
    good = tmp_path / 'm.pt'
    save_model(fitted_model(INPUTS, ('CL', 'CD', 'Cm'), np.random.default_rng(1).normal(
        size=(50, 5))), good)
    node = EstimatorNode(context=context, parameter_overrides=[
        Parameter(f'vehicle.{k}', value=v) for k, v in VEHICLE.to_parameters().items()] + [
        Parameter('use_model_topic', value=False)])
    try:
        for path in (fifo, '/dev/zero'):
            results: list = []
            setter = threading.Thread(target=lambda p=path: results.extend(
                node.set_parameters([Parameter('model', value=str(p))])), daemon=True)
            setter.start()
            setter.join(10.0)                # generous: only a blocked read takes longer
            assert not setter.is_alive(), f'setting model to {path} blocked'
            assert not results[0].successful
            assert 'not a regular file' in results[0].reason, results[0].reason
            assert node.get_parameter('model').value == ''
        assert node.set_parameters([Parameter('model', value=str(good))])[0].successful
        assert node._estimator is not None and node._estimator.model.version == 1
    finally:
        node.destroy_node()
