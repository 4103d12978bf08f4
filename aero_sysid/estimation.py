"""The estimate for one state sample: coefficients, derivatives and whether to trust them.

The estimator node and ``aero-sysid replay`` both call :meth:`Estimator.estimate`, so a replayed
bag carries the numbers the live node would have published. An estimate is valid when the
sample lies inside the model's training envelope and every number is finite. Outside the
envelope it is still published, flagged invalid with the reason; a non-finite estimate (an input
so extreme that the network overflows) is never published, only its status (:attr:`finite`).
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from aero_sysid.arrays import LabelledArray
from aero_sysid.errors import CheckpointError
from aero_sysid.model import AeroModel
from aero_sysid.sampling import Sample


@dataclass(frozen=True)
class Estimate:
    """Coefficients (n_out,) and Jacobian ∂coefficient/∂input (n_out, n_in) at ``stamp`` (s).

    Derivatives are in the inputs' units (1/rad for angles, s/m for airspeed, per unit of a
    non-dimensional rate). ``reason`` is '' when ``valid``.
    """

    stamp: float
    coefficients: np.ndarray
    jacobian: np.ndarray
    valid: bool
    reason: str
    coefficient_names: tuple[str, ...]
    input_names: tuple[str, ...]
    model_version: int

    @property
    def finite(self) -> bool:
        """Whether every coefficient and derivative is finite (only then is it published)."""
        return bool(np.all(np.isfinite(self.coefficients)) and np.all(np.isfinite(self.jacobian)))

    def status(self) -> tuple[int, str, dict[str, str]]:
        """The ``estimate_status`` content: level, message and key/values.

        Level 0 (OK) when valid, 1 (WARN) when outside the envelope, 2 (ERROR) when not finite;
        message 'ok' or the reason; values ``stamp`` (s), ``valid`` and ``model_version``.
        """
        values = {'stamp': f'{self.stamp:.9f}', 'valid': 'true' if self.valid else 'false',
                  'model_version': str(self.model_version)}
        if self.valid:
            return 0, 'ok', values
        return (1 if self.finite else 2), self.reason, values

    def coefficient_array(self) -> LabelledArray:
        """The ``coefficients`` message content: 1-D, labelled by coefficient."""
        return LabelledArray(self.coefficients, self.coefficient_names)

    def derivative_array(self) -> LabelledArray:
        """The ``derivatives`` message content: rows = coefficients, columns = inputs."""
        return LabelledArray(self.jacobian, self.coefficient_names, self.input_names)


class Estimator:
    """Evaluates one model on samples whose inputs come in ``input_names`` order.

    ``input_names`` (default: the model's) may order the inputs differently from the model but
    must name the same set; estimates are reported in the model's input order.

    Raises:
        CheckpointError: the model's inputs are not the samples' inputs.
    """

    def __init__(self, model: AeroModel, input_names: Optional[Sequence[str]] = None) -> None:
        names = tuple(model.input_names if input_names is None else input_names)
        if sorted(names) != sorted(model.input_names):
            raise CheckpointError(f'model inputs {", ".join(model.input_names)} do not match '
                                  f'the sample inputs {", ".join(names)}')
        self.model = model
        self._order = (None if names == model.input_names
                       else np.array([names.index(n) for n in model.input_names]))

    def estimate(self, sample: Sample) -> Estimate:
        """The model's estimate at one sample (inputs (n_in,) in the sampler's order)."""
        x = np.asarray(sample.inputs, dtype=np.float64)
        if self._order is not None:
            x = x[self._order]
        with np.errstate(all='ignore'):   # overflow is reported as a non-finite estimate
            y, jacobian = self.model.evaluate_one(x)
            inside = self.model.in_envelope(x)
        reason = ''
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(jacobian))):
            reason = 'non-finite estimate'
        elif not inside:
            reason = 'outside the training envelope: ' + self._where(x)
        return Estimate(sample.stamp, y, jacobian, not reason, reason, self.model.output_names,
                        self.model.input_names, self.model.version)

    def _where(self, x: np.ndarray) -> str:
        env = self.model.envelope
        out = [f'{n} {v:.4g} not in [{lo:.4g}, {hi:.4g}]'
               for n, v, lo, hi in zip(env.names, x, env.lower, env.upper) if not lo <= v <= hi]
        return '; '.join(out) if out else 'a combination of inputs not seen in training'
