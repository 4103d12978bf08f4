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

from aero_sysid.errors import CheckpointError
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.samples import Sample


@dataclass(frozen=True)
class Estimate:
    """Coefficients (n_out,) and Jacobian ∂coefficient/∂input (n_out, n_in) at ``stamp_ns``.

    Derivatives are in the inputs' units (1/rad for angles, s/m for airspeed, per unit of a
    non-dimensional rate). ``reason`` is '' when ``valid``. ``finite``: every coefficient and
    derivative is finite (only then is the estimate published).
    """

    stamp_ns: int
    coefficients: np.ndarray
    jacobian: np.ndarray
    valid: bool
    reason: str
    coefficient_names: tuple[str, ...]
    input_names: tuple[str, ...]
    model_version: int
    finite: bool

    @property
    def stamp(self) -> float:
        """The state sample's stamp (s)."""
        return self.stamp_ns / NS_PER_S

    def status(self) -> tuple[int, str, dict[str, str]]:
        """The ``estimate_status`` content: level, message and key/values.

        Level 0 (OK) when valid, 1 (WARN) when outside the envelope, 2 (ERROR) when not finite;
        message 'ok' or the reason; values ``stamp`` (s), ``valid`` and ``model_version``.
        """
        sec, nanosec = divmod(self.stamp_ns, NS_PER_S)
        values = {'stamp': f'{sec}.{nanosec:09d}', 'valid': 'true' if self.valid else 'false',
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
            inside = bool(self.model.in_envelope(x))
        return self._estimate(sample.stamp_ns, x, y, jacobian, inside)

    def estimate_many(self, samples: Sequence[Sample]) -> list[Estimate]:
        """:meth:`estimate` of each sample, with the network evaluated over all at once."""
        if not samples:
            return []
        x = np.array([s.inputs for s in samples], dtype=np.float64)         # (N, n_in)
        if self._order is not None:
            x = x[:, self._order]
        with np.errstate(all='ignore'):
            y, jacobian = self.model.evaluate(x)                             # (N, n_out, n_in)
            inside = np.asarray(self.model.in_envelope(x), dtype=bool).tolist()
        finite = (np.isfinite(y).all(axis=1) & np.isfinite(jacobian).all(axis=(1, 2))).tolist()
        return [self._estimate(s.stamp_ns, x[i], y[i], jacobian[i], inside[i], finite[i])
                for i, s in enumerate(samples)]

    def _estimate(self, stamp_ns: int, x: np.ndarray, y: np.ndarray, jacobian: np.ndarray,
                  inside: bool, finite: Optional[bool] = None) -> Estimate:
        if finite is None:
            finite = bool(np.isfinite(y).all() and np.isfinite(jacobian).all())
        reason = ''
        if not finite:
            reason = 'non-finite estimate'
        elif not inside:
            reason = 'outside the training envelope: ' + self._where(x)
        return Estimate(stamp_ns, y, jacobian, not reason, reason, self.model.output_names,
                        self.model.input_names, self.model.version, finite)

    def _where(self, x: np.ndarray) -> str:
        env = self.model.envelope
        out = [f'{n} {v:.4g} not in [{lo:.4g}, {hi:.4g}]'
               for n, v, lo, hi in zip(env.names, x, env.lower, env.upper) if not lo <= v <= hi]
        return '; '.join(out) if out else 'a combination of inputs not seen in training'
