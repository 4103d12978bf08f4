"""The identification network in torch: an ensemble of MLPs, each beside a linear path.

Every member maps standardised inputs to standardised coefficients,

    y = A x + MLP(x),    MLP(x) = W_L σ(… σ(W_1 x + b_1) …) + b_L,

so the MLP only has to learn what the linear model A x + b_L misses. Training initialises A and
b_L from the ordinary-least-squares solution and starts the MLP's output layer at zero, so an
untrained network is the classical linear model. The K members are held as stacked tensors
(member axis first) and trained in one pass; the model's prediction is their mean.
"""

import math
from typing import Callable, Optional, Sequence

import torch
from torch import nn


def _softplus(z: torch.Tensor) -> torch.Tensor:
    # log(1 + e^z) without torch's linear cut-over at z > 20, so it matches the numpy path.
    return torch.logaddexp(z, torch.zeros((), dtype=z.dtype))


ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    'tanh': torch.tanh, 'softplus': _softplus, 'silu': nn.functional.silu}


class EnsembleMLP(nn.Module):
    """K MLP members with linear paths, on standardised inputs and outputs.

    Parameters (state dict keys): ``weights.l`` (K, width_l, width_{l-1}) and ``biases.l``
    (K, width_l) for each hidden layer and, last, the output layer; ``linear`` (K, n_out, n_in)
    when ``linear_path``. ``forward(x)``: x (N, n_in) -> (K, N, n_out).
    """

    def __init__(self, n_inputs: int, n_outputs: int, hidden: Sequence[int], *,
                 activation: str = 'tanh', linear_path: bool = True, members: int = 1,
                 dtype: torch.dtype = torch.float64,
                 generator: Optional[torch.Generator] = None,
                 output_init_scale: float = 0.1) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f'unknown activation {activation!r}; one of {sorted(ACTIVATIONS)}')
        if n_inputs < 1 or n_outputs < 1 or members < 1 or any(h < 1 for h in hidden):
            raise ValueError('inputs, outputs, members and hidden widths must be >= 1')
        self.n_inputs = n_inputs
        self.n_outputs = n_outputs
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        self.linear_path = linear_path
        self.members = members
        self._act = ACTIVATIONS[activation]
        widths = (n_inputs,) + self.hidden + (n_outputs,)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:])):
            # Glorot-uniform per member; the output layer starts small (see module docstring).
            bound = math.sqrt(6.0 / (fan_in + fan_out))
            if i == len(widths) - 2:
                bound *= output_init_scale
            w = (torch.rand(members, fan_out, fan_in, generator=generator, dtype=dtype)
                 * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(members, fan_out, dtype=dtype)))
        if linear_path:
            self.linear = nn.Parameter(torch.zeros(members, n_outputs, n_inputs, dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised outputs of every member, (K, N, n_out), at x (N, n_in)."""
        h = x.unsqueeze(0)                                           # (1, N, n_in)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.matmul(h, w.transpose(1, 2)) + b.unsqueeze(1)  # (K, N, width)
            if i < last:
                h = self._act(h)
        if self.linear_path:
            h = h + torch.matmul(x, self.linear.transpose(1, 2))
        return h

    def mlp_weights(self) -> list[torch.Tensor]:
        """The MLP's weight matrices (not biases or the linear path): what weight decay acts on."""
        return list(self.weights)
