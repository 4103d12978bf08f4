"""Small untrained models shared by the tests (seeded, with physical scalers).

``random_model`` exercises the network itself; ``fitted_model`` has its scalers and envelope
fitted to given inputs, for tests of the ROS wiring that compare two code paths over one model.
"""

from typing import Sequence

import numpy as np
import torch

from aero_sysid.identification.envelope import Envelope
from aero_sysid.identification.model import AeroModel, ModelConfig, Standardiser
from aero_sysid.identification.network import EnsembleMLP

INPUTS = ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')
OUTPUTS = ('CL', 'CD', 'Cm')
# Physical input scales: rad, -, m/s, rad, -.
MEAN = np.array([0.08, 0.0, 25.0, -0.02, 0.5])
SCALE = np.array([0.06, 0.004, 4.0, 0.05, 0.2])


def random_model(hidden=(32, 64), activation='tanh', members=1, linear_path=True,
                 seed=0) -> AeroModel:
    """An untrained model with O(1) random weights and non-trivial scalers."""
    gen = torch.Generator().manual_seed(seed)
    net = EnsembleMLP(5, 3, hidden, activation=activation, linear_path=linear_path,
                      members=members, generator=gen, output_init_scale=1.0)
    with torch.no_grad():
        for b in net.biases:
            b.copy_(0.3 * torch.randn(b.shape, generator=gen, dtype=torch.float64))
        if linear_path:
            net.linear.copy_(torch.randn(net.linear.shape, generator=gen, dtype=torch.float64))
    rng = np.random.default_rng(seed)
    x = MEAN + SCALE * rng.normal(size=(200, 5))
    config = ModelConfig(INPUTS, OUTPUTS, tuple(hidden), activation, linear_path, members,
                         Standardiser(MEAN, SCALE),
                         Standardiser(np.array([0.6, 0.05, 0.0]), np.array([0.4, 0.02, 0.08])),
                         Envelope.from_inputs(x, INPUTS))
    return AeroModel(config, net.state_dict())


def inputs(n: int, seed: int = 1) -> np.ndarray:
    """Random input rows (n, 5) around the factory scalers."""
    return MEAN + SCALE * np.random.default_rng(seed).normal(size=(n, 5))


def fitted_model(input_names: Sequence[str], output_names: Sequence[str], x: np.ndarray, *,
                 hidden: tuple[int, ...] = (8,), seed: int = 0, version: int = 1) -> AeroModel:
    """A model over inputs like ``x`` (N, n_in): its scaler and envelope are fitted to x."""
    rng = np.random.default_rng(seed)
    n_out = len(output_names)
    config = ModelConfig(tuple(input_names), tuple(output_names), hidden, 'tanh', True, 1,
                         Standardiser.fit(x), Standardiser(np.zeros(n_out), np.ones(n_out)),
                         Envelope.from_inputs(x, input_names), version)
    state = {k: rng.normal(scale=0.5, size=shape) for k, shape in config.state_shapes().items()}
    return AeroModel(config, state)


def linear_model(slopes: np.ndarray, intercept: np.ndarray, x: np.ndarray,
                  names: tuple = (INPUTS, OUTPUTS)) -> AeroModel:
    """A one-member model that is exactly C = intercept + slopes·x (identity scalers)."""
    n_out, n_in = slopes.shape
    config = ModelConfig(names[0], names[1], (4,), 'tanh', True, 1,
                         Standardiser(np.zeros(n_in), np.ones(n_in)),
                         Standardiser(np.zeros(n_out), np.ones(n_out)),
                         Envelope.from_inputs(x, names[0]))
    state = {k: np.zeros(shape) for k, shape in config.state_shapes().items()}
    state['weights.0'] = np.ones(state['weights.0'].shape)
    state['biases.1'] = intercept[None]
    state['linear'] = slopes[None]
    return AeroModel(config, state)
