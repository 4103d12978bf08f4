"""The trained artefact: ``AeroModel`` = configuration + weights + scalers + envelope + version.

``AeroModel`` is what the trainer publishes, the checkpoint stores and the estimator evaluates.
Its evaluation never touches torch: at construction the weights are copied once into numpy,
with the input and output standardisation folded into the first and last layers, and the K
ensemble members merged into one wider network (:mod:`aero_sysid.identification.forward_mode`).
"""

import copy
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Optional, Union

import numpy as np
import torch

from aero_sysid.identification.envelope import Envelope
from aero_sysid.identification.forward_mode import (
    ACTIVATIONS,
    DenseLayers,
    ForwardModeNetwork,
    merge_members,
)
from aero_sysid.identification.network import EnsembleMLP

ArrayLike = Union[np.ndarray, torch.Tensor]


@dataclass(frozen=True, eq=False)
class Standardiser:
    """Affine scaling to standard units: ``(value - mean) / scale``, per column."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray, weights: Optional[np.ndarray] = None, *,
            robust: bool = False) -> 'Standardiser':
        """Weighted mean and standard deviation of values (N, n); constant columns get scale 1.

        ``robust``: median and 1.4826 × median absolute deviation instead (unweighted), so rare
        huge outliers neither shift nor inflate the scale.
        """
        values = np.asarray(values, dtype=float)
        if robust:
            mean = np.median(values, axis=0)
            std = 1.4826 * np.median(np.abs(values - mean), axis=0)
        else:
            w = np.ones(len(values)) if weights is None else np.asarray(weights, dtype=float)
            mean = np.average(values, axis=0, weights=w)
            std = np.sqrt(np.average((values - mean) ** 2, axis=0, weights=w))
        tiny = 1e-9 * np.maximum(1.0, np.abs(mean))
        return cls(mean, np.where(std > tiny, std, 1.0))

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able form."""
        return {'mean': self.mean.tolist(), 'scale': self.scale.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], n: int) -> 'Standardiser':
        """Inverse of :meth:`to_dict` for n columns; ValueError when malformed."""
        mean = np.asarray(d['mean'], dtype=float)
        scale = np.asarray(d['scale'], dtype=float)
        if mean.shape != (n,) or scale.shape != (n,):
            raise ValueError(f'scaler must have {n} entries')
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError('scaler has non-finite or non-positive entries')
        return cls(mean, scale)


@dataclass(frozen=True, eq=False)
class ModelConfig:
    """Everything about a model except its weights; stored as JSON beside them.

    ``hidden``: hidden-layer widths; ``members``: ensemble size K; ``metadata``: JSON-able
    training facts (sample counts, losses, seed, wall time).
    """

    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    hidden: tuple[int, ...]
    activation: str
    linear_path: bool
    members: int
    input_scaler: Standardiser
    output_scaler: Standardiser
    envelope: Envelope
    version: int = 0
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """The state-dict key -> tensor shape this architecture has (see EnsembleMLP)."""
        widths = (len(self.input_names),) + self.hidden + (len(self.output_names),)
        shapes: dict[str, tuple[int, ...]] = {}
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
            shapes[f'weights.{i}'] = (self.members, b, a)
            shapes[f'biases.{i}'] = (self.members, b)
        if self.linear_path:
            shapes['linear'] = (self.members, len(self.output_names), len(self.input_names))
        return shapes

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {'input_names': list(self.input_names), 'output_names': list(self.output_names),
                'hidden': list(self.hidden), 'activation': self.activation,
                'linear_path': self.linear_path, 'members': self.members,
                'input_scaler': self.input_scaler.to_dict(),
                'output_scaler': self.output_scaler.to_dict(),
                'envelope': self.envelope.to_dict(), 'version': self.version,
                'metadata': dict(self.metadata)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'ModelConfig':
        """Inverse of :meth:`to_dict`; ValueError naming the field when malformed."""
        try:
            ins = tuple(str(n) for n in d['input_names'])
            outs = tuple(str(n) for n in d['output_names'])
            cfg = cls(input_names=ins, output_names=outs,
                      hidden=tuple(int(h) for h in d['hidden']),
                      activation=str(d['activation']), linear_path=bool(d['linear_path']),
                      members=int(d['members']),
                      input_scaler=Standardiser.from_dict(d['input_scaler'], len(ins)),
                      output_scaler=Standardiser.from_dict(d['output_scaler'], len(outs)),
                      envelope=Envelope.from_dict(d['envelope']), version=int(d['version']),
                      metadata=dict(d.get('metadata', {})))
        except KeyError as exc:
            raise ValueError(f'model config has no field {exc}') from exc
        except (TypeError, ValueError) as exc:
            raise ValueError(f'malformed model config: {exc}') from exc
        if not ins or not outs or len(set(ins)) != len(ins) or len(set(outs)) != len(outs):
            raise ValueError('model config: input and output names must be non-empty, unique')
        if cfg.activation not in ACTIVATIONS:
            raise ValueError(f'model config: unknown activation {cfg.activation!r}')
        if not cfg.hidden or min(cfg.hidden) < 1 or cfg.members < 1:
            raise ValueError('model config: hidden widths and members must be >= 1')
        if cfg.envelope.names != ins:
            raise ValueError('model config: envelope inputs differ from the model inputs')
        return cfg


def network_with_state(config: ModelConfig,
                       state: Mapping[str, torch.Tensor]) -> EnsembleMLP:
    """A torch EnsembleMLP of ``config``'s architecture loaded with ``state`` (strict).

    Raises:
        RuntimeError: the state does not fit the architecture.

    """
    net = EnsembleMLP(len(config.input_names), len(config.output_names), config.hidden,
                      activation=config.activation, linear_path=config.linear_path,
                      members=config.members,
                      generator=torch.Generator().manual_seed(0))  # leaves the global RNG alone
    net.load_state_dict(dict(state), strict=True)
    return net


class AeroModel:
    """A trained identification model: inputs (physical units) -> coefficients and derivatives.

    ``predict(x)``: (N, n_in) -> (N, n_out); ``evaluate(x)``: also the Jacobians
    ∂coefficient/∂input (N, n_out, n_in) in the inputs' units (1/rad, s/m, ...);
    ``evaluate_one(x)``: one sample, (n_in,) -> (n_out,), (n_out, n_in); ``in_envelope(x)``:
    True where x lies in the training envelope. Instances are immutable.
    """

    def __init__(self, config: ModelConfig, state: Mapping[str, ArrayLike]) -> None:
        shapes = config.state_shapes()
        if set(state) != set(shapes):
            raise ValueError(f'state keys {sorted(state)} != {sorted(shapes)}')
        arrays = {}
        for key, shape in shapes.items():
            value = state[key]
            a = (value.detach().cpu().numpy() if isinstance(value, torch.Tensor)
                 else np.asarray(value))
            a = np.array(a, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f'state {key!r} has shape {a.shape}, expected {shape}')
            if not np.all(np.isfinite(a)):
                raise ValueError(f'state {key!r} has non-finite values')
            a.setflags(write=False)
            arrays[key] = a
        self.config = config
        self._state = arrays
        self._network = ForwardModeNetwork(merge_members(self.member_layers()))
        self._n_in = len(config.input_names)

    def member_layers(self) -> list[DenseLayers]:
        """Each member's layers in physical units (scalers folded in)."""
        cfg, s = self.config, self._state
        n_layers = len(cfg.hidden) + 1
        mu_x, sd_x = cfg.input_scaler.mean, cfg.input_scaler.scale
        mu_y, sd_y = cfg.output_scaler.mean, cfg.output_scaler.scale
        members = []
        for m in range(cfg.members):
            w1 = s['weights.0'][m] / sd_x                                  # (h1, n_in)
            b1 = s['biases.0'][m] - w1 @ mu_x
            wo = sd_y[:, None] * s[f'weights.{n_layers - 1}'][m]          # (n_out, h_L)
            a = (sd_y[:, None] * s['linear'][m] / sd_x if cfg.linear_path
                 else np.zeros((len(mu_y), len(mu_x))))
            bo = mu_y + sd_y * s[f'biases.{n_layers - 1}'][m] - a @ mu_x
            members.append(DenseLayers(
                first_weight=w1, first_bias=b1,
                hidden_weights=tuple(s[f'weights.{i}'][m:m + 1] for i in range(1, n_layers - 1)),
                hidden_biases=tuple(s[f'biases.{i}'][m] for i in range(1, n_layers - 1)),
                output_weight=wo, output_bias=bo, linear=a, activation=cfg.activation))
        return members

    @property
    def input_names(self) -> tuple[str, ...]:
        """Model input names, in column order."""
        return self.config.input_names

    @property
    def output_names(self) -> tuple[str, ...]:
        """Coefficient names, in column order."""
        return self.config.output_names

    @property
    def version(self) -> int:
        """Model version: the trainer increments it with every published update."""
        return self.config.version

    @property
    def envelope(self) -> Envelope:
        """The training data's envelope."""
        return self.config.envelope

    @property
    def forward_mode(self) -> ForwardModeNetwork:
        """The numpy forward-mode network (physical units, members merged)."""
        return self._network

    def _check(self, x: np.ndarray, ndim: int) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != ndim or x.shape[-1] != self._n_in:
            want = f'(N, {self._n_in})' if ndim == 2 else f'({self._n_in},)'
            raise ValueError(f'inputs must have shape {want} for {self.input_names}, '
                             f'got {x.shape}')
        return x

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Coefficients (N, n_out) at inputs x (N, n_in)."""
        return self._network.predict(self._check(x, 2))

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients (N, n_out) and derivatives (N, n_out, n_in) at inputs x (N, n_in)."""
        return self._network.evaluate(self._check(x, 2))

    def evaluate_one(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients (n_out,) and derivatives (n_out, n_in) at one input vector x (n_in,)."""
        if type(x) is not np.ndarray or x.shape != (self._n_in,) or x.dtype != np.float64:
            x = self._check(x, 1)
        return self._network.evaluate_one(x)

    def in_envelope(self, x: np.ndarray) -> Union[np.ndarray, bool]:
        """Per sample: is x (N, n_in) or (n_in,) inside the training envelope."""
        return self.config.envelope.contains(x)

    def with_version(self, version: int) -> 'AeroModel':
        """The same model carrying another version number."""
        other = copy.copy(self)
        other.config = replace(self.config, version=int(version))
        return other

    def with_metadata(self, **items: Any) -> 'AeroModel':
        """The same model with entries added to its metadata."""
        other = copy.copy(self)
        other.config = replace(self.config, metadata={**self.config.metadata, **items})
        return other

    def with_linear_shift(self, shift: np.ndarray, centre: np.ndarray) -> 'AeroModel':
        """The model plus shift (x − centre): every slope moved by ``shift`` (n_out, n_in).

        The coefficients at ``centre`` (n_in,) are unchanged; the change lives in each member's
        linear path and output bias, so the estimator, replay and checkpoints carry it as they
        carry any weights.

        Raises:
            ValueError: the model has no linear path, or the shapes do not fit.
        """
        cfg, s = self.config, self._state
        shift, centre = np.asarray(shift, dtype=float), np.asarray(centre, dtype=float)
        if not cfg.linear_path:
            raise ValueError('a linear shift needs a model with a linear path')
        if shift.shape != (len(cfg.output_names), self._n_in) or centre.shape != (self._n_in,):
            raise ValueError(f'shift must be {(len(cfg.output_names), self._n_in)} and centre '
                             f'({self._n_in},), got {shift.shape} and {centre.shape}')
        sd_y = cfg.output_scaler.scale
        last = f'biases.{len(cfg.hidden)}'
        state = dict(s)
        state['linear'] = s['linear'] + shift * cfg.input_scaler.scale / sd_y[:, None]
        state[last] = s[last] + shift @ (cfg.input_scaler.mean - centre) / sd_y
        return AeroModel(cfg, state)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The weights as float64 tensors keyed like EnsembleMLP's state dict (copies)."""
        return {k: torch.from_numpy(v.copy()) for k, v in self._state.items()}

    def network(self) -> EnsembleMLP:
        """A torch EnsembleMLP (standardised units) holding these weights, for training."""
        cfg = self.config
        return network_with_state(cfg, self.state_dict())

    def rescaled_state(self, input_scaler: Standardiser,
                       output_scaler: Standardiser) -> dict[str, torch.Tensor]:
        """The weights re-expressed for other scalers: the same function of physical inputs.

        With x_old = S x_new + t (S = σ'/σ, t = (μ' − μ)/σ) and outputs rescaled by
        r = σ_y/σ_y', only the first layer, the output layer and the linear path change. Used to
        warm-start training when the data's ranges have moved.
        """
        cfg, s = self.config, self._state
        last = len(cfg.hidden)
        scale = input_scaler.scale / cfg.input_scaler.scale                  # S (n_in,)
        shift = (input_scaler.mean - cfg.input_scaler.mean) / cfg.input_scaler.scale
        r = cfg.output_scaler.scale / output_scaler.scale                    # (n_out,)
        offset = (cfg.output_scaler.mean - output_scaler.mean) / output_scaler.scale
        out = {k: v.copy() for k, v in s.items()}
        w1 = s['weights.0']                                                  # (K, h1, n_in)
        out['weights.0'] = w1 * scale
        out['biases.0'] = s['biases.0'] + w1 @ shift
        out[f'weights.{last}'] = r[:, None] * s[f'weights.{last}']
        bias = s[f'biases.{last}']
        if cfg.linear_path:
            a = s['linear']                                                  # (K, n_out, n_in)
            out['linear'] = r[:, None] * a * scale
            bias = bias + a @ shift
        out[f'biases.{last}'] = offset + r * bias
        return {k: torch.from_numpy(v) for k, v in out.items()}

    def torch_function(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The model as a torch function of physical inputs (n_in,) -> mean coefficients.

        Independent of the numpy path (no folding): used to check it with torch.func.jacfwd.
        """
        net = self.network()
        cfg = self.config
        mu_x, sd_x = (torch.from_numpy(cfg.input_scaler.mean), torch.from_numpy(
            cfg.input_scaler.scale))
        mu_y, sd_y = (torch.from_numpy(cfg.output_scaler.mean), torch.from_numpy(
            cfg.output_scaler.scale))

        def f(x: torch.Tensor) -> torch.Tensor:
            y = net((x.reshape(1, -1) - mu_x) / sd_x).mean(dim=0)[0]
            return mu_y + sd_y * y
        return f
