"""Adam on a list of torch tensors, without importing ``torch.optim``'s compiler machinery.

Constructing any ``torch.optim`` optimiser imports ``torch._dynamo`` (with sympy, inductor and
some 800 modules), about 70 MiB of resident memory that a trainer node keeps for its whole
life. :class:`Adam` does the arithmetic of ``torch.optim.Adam`` with its defaults (no weight
decay, no AMSGrad, the single-tensor CPU implementation), operation for operation, so a
training run gives the same weights to the last bit.
"""

from typing import Sequence

import torch


class Adam:
    """Adam (Kingma & Ba) with learning rate ``lr``, moment decays ``betas`` and ``eps``.

    ``zero_grad()`` clears the parameters' gradients (sets them to None); ``step()`` updates
    every parameter that has a gradient.
    """

    def __init__(self, params: Sequence[torch.Tensor], lr: float, *,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        if not lr > 0 or not eps > 0 or not all(0 <= b < 1 for b in betas):
            raise ValueError('Adam needs lr > 0, eps > 0 and betas in [0, 1)')
        self.params = list(params)
        self.lr = float(lr)
        self.betas = (float(betas[0]), float(betas[1]))
        self.eps = float(eps)
        self._first = [torch.zeros_like(p, memory_format=torch.preserve_format)
                       for p in self.params]
        self._second = [torch.zeros_like(p, memory_format=torch.preserve_format)
                        for p in self.params]
        self._steps = [0] * len(self.params)

    def zero_grad(self) -> None:
        """Drop every parameter's gradient."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam update of every parameter with a gradient."""
        beta1, beta2 = self.betas
        for i, (p, m, v) in enumerate(zip(self.params, self._first, self._second)):
            g = p.grad
            if g is None:
                continue
            self._steps[i] += 1
            step = float(self._steps[i])
            m.lerp_(g, 1 - beta1)
            v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
            step_size = self.lr / (1 - beta1 ** step)
            denom = (v.sqrt() / (1 - beta2 ** step) ** 0.5).add_(self.eps)
            p.addcdiv_(m, denom, value=-step_size)
