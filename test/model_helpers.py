"""A small untrained AeroModel with seeded random weights, for tests of the ROS wiring.

The estimator and replay tests compare two code paths over the same model, so any fixed model
serves; training one would only cost time.
"""

from typing import Sequence

import numpy as np

from aero_sysid.envelope import Envelope
from aero_sysid.model import AeroModel, ModelConfig, Standardiser


def random_model(input_names: Sequence[str], output_names: Sequence[str], x: np.ndarray, *,
                 hidden: tuple[int, ...] = (8,), seed: int = 0, version: int = 1) -> AeroModel:
    """A model over inputs like ``x`` (N, n_in): its scaler and envelope are fitted to x."""
    rng = np.random.default_rng(seed)
    n_out = len(output_names)
    config = ModelConfig(tuple(input_names), tuple(output_names), hidden, 'tanh', True, 1,
                         Standardiser.fit(x), Standardiser(np.zeros(n_out), np.ones(n_out)),
                         Envelope.from_inputs(x, input_names), version)
    state = {k: rng.normal(scale=0.5, size=shape) for k, shape in config.state_shapes().items()}
    return AeroModel(config, state)
