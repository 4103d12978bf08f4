"""Training in chunks of rows and with the project's Adam: same results, bounded memory."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from aero_sysid.identification import training
from aero_sysid.identification.adam import Adam
from aero_sysid.identification.network import EnsembleMLP
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.sampling.samples import SampleSet


def _samples(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    y = np.column_stack([np.tanh(x[:, 0]) + 0.3 * x[:, 1], x[:, 2] ** 2 - x[:, 0]])
    y += 0.05 * rng.normal(size=y.shape)
    return SampleSet(np.arange(n) * 0.01, x, y, ('alpha', 'q_hat', 'elevator'), ('CL', 'Cm'),
                     rng.uniform(0.5, 1.5, n))


def test_adam_matches_torch_optim_adam_bit_for_bit():
    gen = torch.Generator().manual_seed(1)
    mine = [torch.randn(3, 8, 5, generator=gen, dtype=torch.float64).requires_grad_(),
            torch.randn(7, generator=gen, dtype=torch.float64).requires_grad_()]
    theirs = [p.detach().clone().requires_grad_() for p in mine]
    optimisers = ((mine, Adam(mine, lr=3e-3)), (theirs, torch.optim.Adam(theirs, lr=3e-3)))
    for _ in range(200):
        for params, opt in optimisers:
            opt.zero_grad()
            sum((torch.sin(3 * p) * p).sum() for p in params).backward()
            opt.step()
    for a, b in zip(mine, theirs):
        assert torch.equal(a, b)


@pytest.mark.parametrize('delta', [None, torch.tensor([0.5, 0.2], dtype=torch.float64)])
def test_chunked_gradient_is_the_one_pass_gradient(delta):
    n = 2 * training.CHUNK_ROWS + 123                 # two full chunks and a partial one
    gen = torch.Generator().manual_seed(2)
    net = EnsembleMLP(3, 2, (16, 8), members=3, generator=gen)
    x = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    y = torch.randn(n, 2, generator=gen, dtype=torch.float64)
    w = torch.rand(n, generator=gen, dtype=torch.float64) + 0.5
    loss, _ = training._loss_backward(net, x, y, w, delta,
                                      lambda: 0.1 * (net.weights[0] ** 2).sum())
    chunked = [p.grad.clone() for p in net.parameters()]
    net.zero_grad(set_to_none=True)
    r = net(x) - y                                     # one pass, the loss written out again
    a = r.abs()
    e = r * r if delta is None else torch.where(a <= delta, r * r, 2 * delta * a - delta ** 2)
    reference = (e.mean(dim=2) * w).sum(dim=1) / w.sum()
    (reference.sum() + 0.1 * (net.weights[0] ** 2).sum()).backward()
    # The loss is a sum of n positive terms in another order: relative error <= n eps.
    sum_order = n * torch.finfo(torch.float64).eps
    torch.testing.assert_close(loss, reference.detach(), rtol=sum_order, atol=0)
    for g, p in zip(chunked, net.parameters()):
        # Gradient terms have both signs: the error bound is n eps of the sum of |terms|, which
        # is O(1) here, hence the absolute part (a lost or doubled chunk errs by O(1/3)).
        torch.testing.assert_close(g, p.grad, rtol=sum_order, atol=sum_order)
    no_grad = training._evaluate_loss(net, x, y, w, delta)
    torch.testing.assert_close(no_grad, reference.detach(), rtol=sum_order, atol=0)


def test_training_passes_never_exceed_a_chunk_and_give_the_one_pass_model(monkeypatch):
    samples = _samples(3 * training.CHUNK_ROWS)
    config = TrainingConfig(hidden=(8, 8), max_epochs=15, patience=None, ensemble=2)
    rows = []
    forward = EnsembleMLP.forward

    def counting(self, x):
        rows.append(len(x))
        return forward(self, x)
    monkeypatch.setattr(EnsembleMLP, 'forward', counting)
    chunked, _ = fit_model(samples, config)
    assert max(rows) <= training.CHUNK_ROWS
    monkeypatch.setattr(training, 'CHUNK_ROWS', len(samples))
    one_pass, _ = fit_model(samples, config)
    x = samples.inputs[::50]
    # Each step's gradient differs by the sum order (n eps ~ 3e-12 relative, above); Adam's
    # m / sqrt(v) amplifies that where a gradient component is near zero, and 2 x 15 steps (the
    # selection run and the refit) compound it: measured up to 3e-10 on predictions of O(1)
    # natively. 1e-7 keeps a wide margin and is still far below the training noise (0.05).
    np.testing.assert_allclose(chunked.predict(x), one_pass.predict(x), rtol=0, atol=1e-7)


def test_training_does_not_import_the_torch_compiler():
    """torch.optim would import torch._dynamo: ~800 modules, ~70 MiB a trainer node keeps."""
    code = ('import sys, numpy as np\n'
            'from aero_sysid.sampling.samples import SampleSet\n'
            'from aero_sysid.identification.training import (fit_model, IncrementalTrainer,\n'
            '    TrainingConfig)\n'
            'x = np.random.default_rng(0).normal(size=(300, 2))\n'
            "s = SampleSet(np.arange(300.0), x, x @ [[1.0], [2.0]], ('alpha', 'q_hat'), "
            "('CL',))\n"
            'config = TrainingConfig(hidden=(4,), max_epochs=5, ensemble=2)\n'
            'fit_model(s, config)\n'
            "t = IncrementalTrainer(config, ('alpha', 'q_hat'), ('CL',))\n"
            't.add(s)\n'
            't.update(1.0)\n'
            "print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.split()[-1] == 'False'
