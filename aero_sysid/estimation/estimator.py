"""The estimate for one state sample: coefficients, derivatives and whether to trust them.

The estimator node and ``aero-sysid replay`` both call :meth:`Estimator.estimate`, so a replayed
bag carries the numbers the live node would have published. An estimate is valid when the
sample lies inside the model's training envelope and every number is finite. Outside the
envelope it is still published, flagged invalid with the reason; a non-finite estimate (an input
so extreme that the network overflows) is never published, only its status (:attr:`finite`).

Every estimate carries one standard deviation per coefficient and derivative
(:mod:`aero_sysid.identification.uncertainty`; NaN for a model without a noise model). A checked
derivative whose σ exceeds ``max_relative_std`` × its magnitude is not identifiable from the
flight the model was trained on: the estimate stays valid, its status is WARN naming it.
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from aero_sysid.errors import CheckpointError
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.uncertainty import NoiseModel, UncertainModel
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.samples import Sample


@dataclass(frozen=True)
class Estimate:
    """Coefficients (n_out,) and Jacobian ∂coefficient/∂input (n_out, n_in) at ``stamp_ns``.

    Derivatives are in the inputs' units (1/rad for angles, s/m for airspeed, per unit of a
    non-dimensional rate). ``reason`` is '' when ``valid``. ``finite``: every coefficient and
    derivative is finite (only then is the estimate published). ``coefficients_std`` and
    ``jacobian_std``: one standard deviation of each, same shapes and units (NaN: unknown);
    ``not_identifiable``: the checked derivatives ('Cm/elevator', ...) whose σ is too large.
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
    coefficients_std: np.ndarray
    jacobian_std: np.ndarray
    not_identifiable: tuple[str, ...] = ()

    @property
    def stamp(self) -> float:
        """The state sample's stamp (s)."""
        return self.stamp_ns / NS_PER_S

    def status(self) -> tuple[int, str, dict[str, str]]:
        """The ``estimate_status`` content: level, message and key/values.

        Level 0 (OK) when valid, 1 (WARN) when outside the envelope or valid with a derivative
        not identifiable (message 'not identifiable: Cm/elevator, ...'), 2 (ERROR) when not
        finite; message 'ok' or the reason; values ``stamp`` (s), ``valid`` and
        ``model_version``.
        """
        sec, nanosec = divmod(self.stamp_ns, NS_PER_S)
        values = {'stamp': f'{sec}.{nanosec:09d}', 'valid': 'true' if self.valid else 'false',
                  'model_version': str(self.model_version)}
        if self.valid:
            if self.not_identifiable:
                return 1, 'not identifiable: ' + ', '.join(self.not_identifiable), values
            return 0, 'ok', values
        return (1 if self.finite else 2), self.reason, values

    def coefficient_array(self) -> LabelledArray:
        """The ``coefficients`` message content: 1-D, labelled by coefficient."""
        return LabelledArray(self.coefficients, self.coefficient_names)

    def derivative_array(self) -> LabelledArray:
        """The ``derivatives`` message content: rows = coefficients, columns = inputs."""
        return LabelledArray(self.jacobian, self.coefficient_names, self.input_names)

    def coefficient_std_array(self) -> LabelledArray:
        """The ``coefficients_std`` message content: the layout of ``coefficients``."""
        return LabelledArray(self.coefficients_std, self.coefficient_names)

    def derivative_std_array(self) -> LabelledArray:
        """The ``derivatives_std`` message content: the layout of ``derivatives``."""
        return LabelledArray(self.jacobian_std, self.coefficient_names, self.input_names)


# The derivatives checked for identifiability by default (those present in the model), and the
# σ / |value| above which one is flagged: at 0.5 the ±2σ interval includes zero, the usual
# flight-test reading of a parameter the data did not determine.
CHECKED_DERIVATIVES = ('CL/alpha', 'Cm/alpha', 'Cm/q_hat', 'Cm/elevator', 'Cl/beta', 'Cl/p_hat',
                       'Cl/aileron', 'Cn/beta', 'Cn/r_hat', 'Cn/rudder')
MAX_RELATIVE_STD = 0.5


class Estimator:
    """Evaluates one model on samples whose inputs come in ``input_names`` order.

    ``input_names`` (default: the model's) may order the inputs differently from the model but
    must name the same set; estimates are reported in the model's input order. ``checked``:
    'coefficient/input' derivatives tested for identifiability (those the model lacks are
    skipped), flagged when σ > ``max_relative_std`` × |value|. With a noise model the members
    are evaluated one by one (:class:`UncertainModel`); without, the merged network, σ NaN.

    Raises:
        CheckpointError: the model's inputs are not the samples' inputs.
    """

    def __init__(self, model: AeroModel, input_names: Optional[Sequence[str]] = None, *,
                 checked: Sequence[str] = CHECKED_DERIVATIVES,
                 max_relative_std: float = MAX_RELATIVE_STD) -> None:
        names = tuple(model.input_names if input_names is None else input_names)
        if sorted(names) != sorted(model.input_names):
            raise CheckpointError(f'model inputs {", ".join(model.input_names)} do not match '
                                  f'the sample inputs {", ".join(names)}')
        self.model = model
        self._order = (None if names == model.input_names
                       else np.array([names.index(n) for n in model.input_names]))
        self._noise = NoiseModel.from_model(model) is not None
        self._uncertain = UncertainModel(model) if self._noise else None
        pairs = [tuple(c.split('/', 1)) for c in checked if '/' in c]
        pairs = [(o, i) for o, i in pairs if o in model.output_names and i in model.input_names]
        self._checked = tuple(f'{o}/{i}' for o, i in pairs)
        self._flat = np.array([model.output_names.index(o) * len(model.input_names)
                               + model.input_names.index(i) for o, i in pairs], dtype=int)
        self._ratio = float(max_relative_std)
        n_out, n_in = len(model.output_names), len(model.input_names)
        self._nan_y, self._nan_j = np.full(n_out, np.nan), np.full((n_out, n_in), np.nan)

    def estimate(self, sample: Sample) -> Estimate:
        """The model's estimate at one sample (inputs (n_in,) in the sampler's order)."""
        x = np.asarray(sample.inputs, dtype=np.float64)
        if self._order is not None:
            x = x[self._order]
        with np.errstate(all='ignore'):   # overflow is reported as a non-finite estimate
            if self._uncertain is not None:
                y, jacobian, y_std, j_std = self._uncertain.evaluate_one(x)
            else:
                y, jacobian = self.model.evaluate_one(x)
                y_std, j_std = self._nan_y, self._nan_j
            inside = bool(self.model.in_envelope(x))
        return self._estimate(sample.stamp_ns, x, y, jacobian, y_std, j_std, inside)

    def estimate_many(self, samples: Sequence[Sample]) -> list[Estimate]:
        """:meth:`estimate` of each sample, with the network evaluated over all at once."""
        if not samples:
            return []
        x = np.array([s.inputs for s in samples], dtype=np.float64)         # (N, n_in)
        if self._order is not None:
            x = x[:, self._order]
        with np.errstate(all='ignore'):
            if self._uncertain is not None:
                y, jacobian, y_std, j_std = self._uncertain.evaluate(x)
            else:
                y, jacobian = self.model.evaluate(x)                         # (N, n_out, n_in)
                y_std = np.broadcast_to(self._nan_y, y.shape)
                j_std = np.broadcast_to(self._nan_j, jacobian.shape)
            inside = np.asarray(self.model.in_envelope(x), dtype=bool).tolist()
        finite = (np.isfinite(y).all(axis=1) & np.isfinite(jacobian).all(axis=(1, 2))).tolist()
        return [self._estimate(s.stamp_ns, x[i], y[i], jacobian[i], y_std[i], j_std[i],
                               inside[i], finite[i])
                for i, s in enumerate(samples)]

    def _estimate(self, stamp_ns: int, x: np.ndarray, y: np.ndarray, jacobian: np.ndarray,
                  y_std: np.ndarray, j_std: np.ndarray, inside: bool,
                  finite: Optional[bool] = None) -> Estimate:
        if finite is None:
            finite = bool(np.isfinite(y).all() and np.isfinite(jacobian).all())
        reason = ''
        if not finite:
            reason = 'non-finite estimate'
        elif not inside:
            reason = 'outside the training envelope: ' + self._where(x)
        flagged: tuple[str, ...] = ()
        if self._noise and self._checked:
            bad = j_std.take(self._flat) > self._ratio * np.abs(jacobian.take(self._flat))
            if bad.any():
                flagged = tuple(c for c, b in zip(self._checked, bad.tolist()) if b)
        return Estimate(stamp_ns, y, jacobian, not reason, reason, self.model.output_names,
                        self.model.input_names, self.model.version, finite, y_std, j_std,
                        flagged)

    def _where(self, x: np.ndarray) -> str:
        env = self.model.envelope
        out = [f'{n} {v:.4g} not in [{lo:.4g}, {hi:.4g}]'
               for n, v, lo, hi in zip(env.names, x, env.lower, env.upper) if not lo <= v <= hi]
        return '; '.join(out) if out else 'a combination of inputs not seen in training'


def derivative_verdicts(model: AeroModel, inputs: np.ndarray,
                        max_relative_std: float = MAX_RELATIVE_STD) -> list[str]:
    """One line per derivative at the median of ``inputs`` (N, n_in, model order): ±2σ, verdict.

    Verdict 'identified' when σ <= ``max_relative_std`` × |value|, 'not identifiable' otherwise,
    'σ unknown' for a model without a noise model.
    """
    x = np.nanmedian(np.asarray(inputs, dtype=float), axis=0)
    est = Estimator(model).estimate(Sample(0, x, None))
    lines = []
    for o, c in enumerate(model.output_names):
        for i, n in enumerate(model.input_names):
            value, std = float(est.jacobian[o, i]), float(est.jacobian_std[o, i])
            verdict = ('σ unknown' if not np.isfinite(std) else 'identified'
                       if std <= max_relative_std * abs(value) else 'not identifiable')
            lines.append(f'{c}/{n:<10} {value:+11.4g} ± {2 * std:<9.3g} {verdict}')
    return lines
