"""Significance of a loss over repeated flights: Student's t tail and Holm's correction.

A figure "loses" in the studies when the network − OLS difference, averaged over n repeated
flights, exceeds its standard error. For an estimator exactly as good as OLS that happens with
probability P(t_{n−1} > 1) per figure (0.18 for six flights), so over many figures some losses
are expected by chance. :func:`student_t_sf` gives that tail and the one-sided p-value of a
paired t statistic; :func:`holm_adjusted` controls the chance of any false loss over a table.
"""

import math
from typing import Sequence

from aero_sysid.errors import ConfigError


def student_t_sf(t: float, dof: int) -> float:
    """P(T > t) for Student's t with ``dof`` (integer ≥ 1) degrees of freedom.

    Exact finite series in θ = atan(t / √dof) (Abramowitz & Stegun 26.7.3 and 26.7.4, the
    central probability A = P(|T| < |t|)), so no special-function library is needed.

    Raises:
        ConfigError: ``dof`` not a positive integer (as ``calibration.chi2_quantile`` does).
    """
    if dof < 1 or int(dof) != dof:
        raise ConfigError(f'dof must be a positive integer, got {dof!r}')
    if math.isnan(t):
        return math.nan
    if math.isinf(t):
        return 0.0 if t > 0 else 1.0
    theta = math.atan(abs(t) / math.sqrt(dof))
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for k in range(1, dof // 2):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        central = s * total
    else:
        total = 0.0
        if dof > 1:
            term, total = 1.0, 1.0
            for k in range(1, (dof - 1) // 2):
                term *= c2 * (2 * k) / (2 * k + 1)
                total += term
        central = (2.0 / math.pi) * (theta + s * math.cos(theta) * total)
    upper = 0.5 * (1.0 - central)
    return upper if t >= 0 else 1.0 - upper


def holm_adjusted(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given (NaN entries stay NaN, uncounted).

    A figure whose adjusted p is below α is a loss with a family-wise error rate of at most α
    over all the figures tested together.
    """
    tested = sorted((p, i) for i, p in enumerate(p_values) if not math.isnan(p))
    out = [math.nan] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(tested):
        running = max(running, min(1.0, (len(tested) - rank) * p))
        out[i] = running
    return out
