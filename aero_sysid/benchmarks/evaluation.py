"""Figures 1 and 2: derivative evaluation of the identification network, four ways.

The project's forward-mode pass
(:class:`~aero_sysid.identification.forward_mode.ForwardModeNetwork`) against
``torch.func.jacfwd``, ``torch.autograd.functional.jacobian`` and central finite differences, all
on the same weights; batches also with the network's float32 option (its error against float64 is
reported beside it). The torch alternatives run :func:`torch_network`, the network rebuilt from the
same :class:`~aero_sysid.identification.forward_mode.DenseLayers` in float64; finite differences
use the numpy forward pass (all 2·n_in perturbed inputs in one call). Every alternative takes and
returns numpy arrays, as the estimator does, so conversions are part of its cost. Each method's
Jacobian is compared with the forward-mode one so a fast wrong answer cannot pass.
"""

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from aero_sysid.benchmarks.timing import time_call
from aero_sysid.identification.forward_mode import DenseLayers, ForwardModeNetwork
from aero_sysid.identification.network import ACTIVATIONS as TORCH_ACTIVATIONS

SINGLE_METHODS = ('forward_mode', 'jacfwd', 'autograd', 'finite_diff')
BATCH_METHODS = ('forward_mode', 'forward_mode_float32', 'vmap_jacfwd')
# Relative step of the central differences: cube root of float64 epsilon, the error optimum.
FD_STEP = float(np.finfo(float).eps) ** (1.0 / 3.0)


def torch_network(layers: DenseLayers) -> Callable[[torch.Tensor], torch.Tensor]:
    """The network of ``layers`` as a torch function of one input (n_in,) → outputs (n_out,).

    Written for one sample so ``torch.func.vmap`` batches it; float64 and the activations of
    :mod:`aero_sysid.identification.network`, like the numpy pass.
    """
    def t(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)

    act: Callable[[torch.Tensor], torch.Tensor] = TORCH_ACTIVATIONS[layers.activation]
    k = layers.members
    w1, b1 = t(layers.first_weight), t(layers.first_bias)
    hidden = [(t(w), t(b)) for w, b in zip(layers.hidden_weights, layers.hidden_biases)]
    wo, bo, lin = t(layers.output_weight), t(layers.output_bias), t(layers.linear)

    def f(x: torch.Tensor) -> torch.Tensor:
        h = act(w1 @ x + b1)                                  # (K·h1,)
        for w, b in hidden:                                   # w (K, h_next, h)
            h = act((w @ h.reshape(k, -1, 1)).reshape(-1) + b)
        return wo @ h + bo + lin @ x                          # (n_out,)

    return f


def finite_difference_jacobian(net: ForwardModeNetwork, x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian (n_out, n_in) at x (n_in,), one batched forward call."""
    n = x.shape[0]
    step = FD_STEP * np.maximum(1.0, np.abs(x))                # (n_in,)
    offsets = np.diag(step)
    y = net.predict(np.concatenate([x + offsets, x - offsets]))  # (2·n_in, n_out)
    return ((y[:n] - y[n:]) / (2.0 * step[:, None])).T


@dataclass(frozen=True)
class EvaluationResult:
    """Per-method single-sample time (µs), batch throughput (samples/s) and Jacobian error.

    ``max_error``: the largest |J_method − J_forward_mode| over the test points, relative to the
    largest |J_forward_mode| (per method; forward mode is 0 by definition);
    ``float32_entry_error``: for the float32 batch, the largest error of any Jacobian entry
    relative to that entry's largest magnitude over the batch; ``torch_rebuild``:
    the largest |f_rebuilt(x) − f_reference(x)| relative to the largest |f_reference(x)| when a
    reference torch function was given (NaN otherwise).
    """

    single_sample_us: dict[str, float]
    batch_samples_per_s: dict[str, float]
    max_error: dict[str, float]
    batch_size: int
    network: str
    torch_rebuild: float
    float32_entry_error: float


def describe(layers: DenseLayers) -> str:
    """A short architecture string, e.g. ``5→32→64→3 tanh ×4 members``."""
    k = layers.members
    widths = [layers.n_inputs, layers.first_weight.shape[0] // k]
    widths += [w.shape[1] for w in layers.hidden_weights]
    text = '→'.join(str(w) for w in widths + [layers.n_outputs]) + f' {layers.activation}'
    return text + (f' ×{k} members' if k > 1 else '')


JacobianFn = Callable[[np.ndarray], np.ndarray]


def single_sample_methods(layers: DenseLayers, net: ForwardModeNetwork) -> dict[str, JacobianFn]:
    """Method name → function x (n_in,) → Jacobian (n_out, n_in), numpy in and out."""
    f = torch_network(layers)
    jacfwd = torch.func.jacfwd(f)

    def autograd(x: np.ndarray) -> np.ndarray:
        return torch.autograd.functional.jacobian(f, torch.from_numpy(x)).numpy()

    return {
        'forward_mode': lambda x: net.evaluate_one(x)[1],
        'jacfwd': lambda x: jacfwd(torch.from_numpy(x)).numpy(),
        'autograd': autograd,
        'finite_diff': lambda x: finite_difference_jacobian(net, x),
    }


def measure(layers: DenseLayers, points: np.ndarray, *, batch_size: int = 1000,
            blocks: int = 15, block_s: float = 0.02,
            reference: Optional[Callable[[torch.Tensor], torch.Tensor]] = None
            ) -> EvaluationResult:
    """Time every method at ``points`` (M, n_in), model inputs in physical units.

    Single-sample timings cycle through the points; the batch timings use ``batch_size`` rows (the
    points repeated as needed). ``reference``: the model's own torch function (e.g.
    :meth:`~aero_sysid.identification.model.AeroModel.torch_function`), to check that
    :func:`torch_network` rebuilt the same function. Call with ``torch.set_num_threads(1)`` for
    one-core figures.
    """
    net = ForwardModeNetwork(layers)
    rebuild_error = float('nan')
    if reference is not None:
        with torch.no_grad():
            mine = torch.stack([torch_network(layers)(torch.from_numpy(x)) for x in points])
            theirs = torch.stack([reference(torch.from_numpy(x)) for x in points])
        rebuild_error = float((mine - theirs).abs().max() / theirs.abs().max().clamp_min(1e-300))
    points = np.ascontiguousarray(points, dtype=float)
    methods = single_sample_methods(layers, net)
    exact = np.stack([net.evaluate_one(x)[1] for x in points])      # (M, n_out, n_in)
    scale = max(float(np.abs(exact).max()), 1e-12)
    single, error = {}, {}
    for name, fn in methods.items():
        jac = np.stack([fn(x) for x in points])
        error[name] = float(np.abs(jac - exact).max()) / scale
        cycle = iter(np.resize(np.arange(len(points)), 1 << 20))
        single[name] = time_call(lambda: fn(points[next(cycle)]), blocks=blocks,
                                 block_s=block_s).median_us
    batch = np.resize(points, (batch_size, points.shape[1]))
    vmapped = torch.func.vmap(torch.func.jacfwd(torch_network(layers)))
    net32 = ForwardModeNetwork(layers, dtype=np.float32)
    batch_fns = {
        'forward_mode': lambda: net.evaluate(batch),
        'forward_mode_float32': lambda: net32.evaluate(batch),
        'vmap_jacfwd': lambda: vmapped(torch.from_numpy(batch)).numpy(),
    }
    jac_fm = net.evaluate(batch)[1]
    jac32 = net32.evaluate(batch)[1].astype(float)
    error['forward_mode_float32'] = float(np.abs(jac32 - jac_fm).max()) / scale
    entry_error = float((np.abs(jac32 - jac_fm).max(axis=0)
                         / np.maximum(np.abs(jac_fm).max(axis=0), 1e-300)).max())
    error['vmap_jacfwd'] = float(np.abs(batch_fns['vmap_jacfwd']() - jac_fm).max()) / scale
    throughput = {name: batch_size / time_call(fn, blocks=max(3, blocks // 3),
                                               block_s=block_s * 5).median_s
                  for name, fn in batch_fns.items()}
    return EvaluationResult(single, throughput, error, batch_size, describe(layers),
                            rebuild_error, entry_error)
