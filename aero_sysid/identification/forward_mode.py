"""Forward-mode derivatives of the identification network in numpy (the paper's HPNs, §3.2).

Every hidden unit carries its value together with its derivatives with respect to each network
input ("hyperdimensional processing neurons"). A layer maps the pair (value h, tangent T) to

    z = W h + b,    h' = σ(z),    T' = diag(σ'(z)) W T,

so after the last layer the tangent is the Jacobian J = W_L·diag(σ'(z_{L-1}))·…·W_1, plus the
constant matrix of the linear path. Values and derivatives come out of the same pass. For
batches the same product is taken from the output end instead (n_out < n_in directions through
the hidden layers), after a values pass that keeps every σ'(z).

The weights held here are in physical units: the input and output standardisation is folded into
the first and last layers, so ``evaluate`` takes inputs in their own units (rad, m/s, ...) and
returns coefficients and ∂coefficient/∂input directly.

An ensemble of K members is merged into one network K times wider: the first layers are stacked,
every later hidden layer is block-diagonal (stored as its K diagonal blocks and applied as one
stacked matrix product, so nothing multiplies the zero blocks) and the output layer averages the
members. One call then costs about as much as one member: at this size the numpy call overhead,
not the arithmetic, sets the single-sample time.
"""

from dataclasses import dataclass, replace
from typing import Callable, Optional, Sequence

import numpy as np

# Activation name -> function z -> (value, derivative) that writes the value over z (a
# temporary or buffer of the caller's) and returns z with it, written with as few numpy calls
# and temporaries as possible because the single-sample path is call-overhead bound.
ActivationFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _tanh(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.tanh(z, out=z)
    d = h * h
    return h, np.subtract(1.0, d, out=d)


def _softplus(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = 0.5 + 0.5 * np.tanh(0.5 * z)          # logistic sigmoid without overflow
    return np.logaddexp(0.0, z, out=z), s


def _silu(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = 0.5 + 0.5 * np.tanh(0.5 * z)
    h = np.multiply(z, s, out=z)
    return h, s + h * (1.0 - s)


ACTIVATIONS: dict[str, ActivationFn] = {'tanh': _tanh, 'softplus': _softplus, 'silu': _silu}


@dataclass(frozen=True)
class DenseLayers:
    """The weights of one network (or merged ensemble) in physical units, as numpy arrays.

    With K members of hidden widths h_1..h_L, n_in inputs and n_out outputs:
    ``first_weight`` (K·h_1, n_in), ``first_bias`` (K·h_1,); ``hidden_weights[l]``
    (K, h_{l+1}, h_l) — the diagonal blocks of a block-diagonal matrix — and ``hidden_biases[l]``
    (K·h_{l+1},); ``output_weight`` (n_out, K·h_L) (already divided by K, so it averages),
    ``output_bias`` (n_out,); ``linear`` (n_out, n_in), the linear path (zeros when unused).
    """

    first_weight: np.ndarray
    first_bias: np.ndarray
    hidden_weights: tuple[np.ndarray, ...]
    hidden_biases: tuple[np.ndarray, ...]
    output_weight: np.ndarray
    output_bias: np.ndarray
    linear: np.ndarray
    activation: str

    @property
    def members(self) -> int:
        """Number of merged ensemble members K."""
        if self.hidden_weights:
            return int(self.hidden_weights[0].shape[0])
        return 1

    @property
    def n_inputs(self) -> int:
        """Number of network inputs."""
        return int(self.first_weight.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of network outputs."""
        return int(self.output_weight.shape[0])


def merge_members(members: Sequence[DenseLayers]) -> DenseLayers:
    """Merge K single networks of one architecture into one network that outputs their mean.

    The result's hidden layers are block-diagonal (one block per member); its output layer is the
    members' output layers side by side divided by K, its biases and linear path the means.
    """
    if not members:
        raise ValueError('no members to merge')
    k = len(members)
    for m in members:
        if m.members != 1:
            raise ValueError('members must be single networks')
        if (m.activation != members[0].activation
                or m.first_weight.shape != members[0].first_weight.shape
                or [w.shape for w in m.hidden_weights]
                != [w.shape for w in members[0].hidden_weights]
                or m.output_weight.shape != members[0].output_weight.shape):
            raise ValueError('members have different architectures')
    n_hidden = len(members[0].hidden_weights)
    return DenseLayers(
        first_weight=np.concatenate([m.first_weight for m in members]),
        first_bias=np.concatenate([m.first_bias for m in members]),
        hidden_weights=tuple(np.concatenate([m.hidden_weights[i] for m in members])
                             for i in range(n_hidden)),
        hidden_biases=tuple(np.concatenate([m.hidden_biases[i] for m in members])
                            for i in range(n_hidden)),
        output_weight=np.concatenate([m.output_weight for m in members], axis=1) / k,
        output_bias=np.mean([m.output_bias for m in members], axis=0),
        linear=np.mean([m.linear for m in members], axis=0),
        activation=members[0].activation)


def stack_members(members: Sequence[DenseLayers]) -> DenseLayers:
    """Merge K single networks into one that outputs every member: (K·n_out,), member-major.

    As :func:`merge_members`, but the output layer is block-diagonal (member m's outputs are rows
    m·n_out … (m+1)·n_out − 1) and the output biases and linear paths are stacked, not averaged.
    """
    merged = merge_members(members)
    k, n_out = len(members), members[0].n_outputs
    h_last = members[0].output_weight.shape[1]
    output = np.zeros((k * n_out, k * h_last))
    for m, layers in enumerate(members):
        output[m * n_out:(m + 1) * n_out, m * h_last:(m + 1) * h_last] = layers.output_weight
    return replace(merged, output_weight=output,
                   output_bias=np.concatenate([m.output_bias for m in members]),
                   linear=np.concatenate([m.linear for m in members]))

# OpenBLAS (numpy's BLAS) splits one matrix product over threads once m·n·k exceeds 4·65536;
# on this project's busy 2-core machines a split product of this size runs several times
# slower than on one thread, so batched chunks are sized to keep every product below it.
BLAS_SPLIT_SIZE = 4 * 65536
MAX_CHUNK = 256


def default_chunk(layers: DenseLayers) -> int:
    """The largest chunk up to :data:`MAX_CHUNK` whose batched products stay under the split.

    Each product of the batched pass multiplies an (m, k) weight block by (k, chunk) columns:
    the first layer (h1, n_in + 1), the hidden layers (h_l+1, h_l + 1), the adjoint steps
    (h_l, h_l+1) and the last one (n_in, K·h1).
    """
    k = layers.members
    widths = [layers.first_weight.shape[0] // k] + [w.shape[1] for w in layers.hidden_weights]
    blocks = [widths[0] * (layers.n_inputs + 1), layers.n_inputs * k * widths[0],
              layers.n_outputs * k * (widths[-1] + 1)]
    blocks += [b * (a + 1) for a, b in zip(widths, widths[1:])]
    if len(widths) == 1:
        blocks.append(layers.n_outputs * layers.n_inputs * k * widths[0])
    return max(1, min(MAX_CHUNK, BLAS_SPLIT_SIZE // max(blocks)))


def _cast(layers: DenseLayers, dtype: np.dtype) -> DenseLayers:
    def c(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=dtype)
    return DenseLayers(c(layers.first_weight), c(layers.first_bias),
                       tuple(c(w) for w in layers.hidden_weights),
                       tuple(c(b) for b in layers.hidden_biases),
                       c(layers.output_weight), c(layers.output_bias), c(layers.linear),
                       layers.activation)


class ForwardModeNetwork:
    """Values and input Jacobians of a (merged) network, numpy only.

    ``evaluate(x)``: x (N, n_in) -> y (N, n_out), J (N, n_out, n_in), batched over chunks of
    ``chunk`` samples so the working set stays in cache; ``evaluate_one(x)``: the single-sample
    fast path, x (n_in,) -> y (n_out,), J (n_out, n_in); ``predict(x)``: values only.
    ``dtype``: float64 (default, exact to rounding) or float32, for bulk evaluation at over
    twice the batched throughput: its values and Jacobian entries agree with float64 to about
    1e-6 of each entry's largest magnitude over a flight (the tests hold it to 1e-5), three
    orders of magnitude below the identification error itself.

    The single-sample path is forward mode (the paper's HPNs): the first layer's tangent
    diag(σ'(z_1))·W_1 is folded into the next layer's weights once, C_i = W_2[:, i] ⊗ W_1[i, :],
    so the next pre-activation tangent is one product C·σ'(z_1), and every later layer's
    tangent update one matrix product per member over the n_in directions. The batched path
    computes the same Jacobian product from the output end (see ``_evaluate_chunk``), which
    costs n_out instead of n_in directions per hidden-to-hidden layer. ``chunk`` (default: the
    largest up to 256 that keeps every matrix product under :data:`BLAS_SPLIT_SIZE`) sets the
    samples per pass.
    """

    def __init__(self, layers: DenseLayers, *, chunk: Optional[int] = None,
                 dtype: type = np.float64) -> None:
        if layers.activation not in ACTIVATIONS:
            raise ValueError(f'unknown activation {layers.activation!r}')
        if chunk is None:
            chunk = default_chunk(layers)
        if chunk < 1:
            raise ValueError('chunk must be >= 1')
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError('dtype must be float64 or float32')
        layers = _cast(layers, self.dtype)
        self.layers = layers
        self.chunk = int(chunk)
        self._act = ACTIVATIONS[layers.activation]
        k = self._k = layers.members
        n_in = self._n_in = layers.n_inputs
        n_out = self._n_out = layers.n_outputs
        h1 = layers.first_weight.shape[0] // k
        w1 = layers.first_weight.reshape(k, h1, n_in)
        # Values only (predict): per-member matrices, member axis first; shapes in comments.
        self._w1t = w1.transpose(0, 2, 1).copy()                         # (K, n_in, h1)
        self._b1 = layers.first_bias.reshape(k, 1, h1)                   # (K, 1, h1)
        h_last = layers.output_weight.shape[1] // k
        self._wot = (layers.output_weight.reshape(n_out, k, h_last)
                     .transpose(1, 2, 0).copy())                         # (K, h_L, n_out)
        self._wt = tuple(w.transpose(0, 2, 1).copy()
                         for w in layers.hidden_weights)                 # (K, h_l, h_l+1)
        self._b = tuple(b.reshape(k, 1, -1) for b in layers.hidden_biases)
        self._linear = layers.linear
        self._linear_t = layers.linear.T.copy()                          # (n_in, n_out)
        self._bias_out = layers.output_bias
        # Both derivative paths: units on rows (member blocks stacked), directions (and, when
        # batched, samples) on columns, so the output layer needs no member sum.
        w_first = layers.first_weight                                     # (K·h1, n_in)
        if layers.hidden_weights:
            w2 = layers.hidden_weights[0]                                 # (K, h2, h1)
            # c1[m, j·n_in + a, i] = W_2[m, j, i] · W_1[m, i, a]
            self._c1 = np.einsum('mji,mia->mjai', w2, w1).reshape(k, -1, h1)
        else:
            # c1[o·n_in + a, (m, i)] = W_out[o, (m, i)] · W_1[(m, i), a]
            self._c1 = np.einsum('oi,ia->oai', layers.output_weight, w_first).reshape(
                n_out * n_in, k * h1)
        self._col1 = (k, h1, 1)
        # Batched path: each layer's weights with its bias as one more column, (K, h1, n_in + 1)
        # and (K, h_l+1, h_l + 1), and the output weights with a zero column per member.
        self._widths = (h1,) + tuple(w.shape[1] for w in layers.hidden_weights)
        self._w1a = np.concatenate([w1, layers.first_bias.reshape(k, h1, 1)], axis=2)
        self._hidden_a = tuple(np.concatenate([w, b.reshape(k, -1, 1)], axis=2)
                               for w, b in zip(layers.hidden_weights, layers.hidden_biases))
        wo_a = np.zeros((n_out, k, h_last + 1), dtype=self.dtype)
        wo_a[:, :, :-1] = layers.output_weight.reshape(n_out, k, h_last)
        self._wo_a = wo_a.reshape(n_out, -1)                             # (n_out, K·(h_L + 1))
        # The batched Jacobian is accumulated from the outputs back (see ``_evaluate_chunk``):
        # adjoints (n_out, K, h_l, c); the output layer folded into the last hidden layer,
        # e[o, m, i, j] = W_out[o, (m, j)] · W_L[m, j, i]; the earlier hidden layers transposed;
        # the first layer's weights with all members' units side by side, (n_in, K·h1).
        if layers.hidden_weights:
            self._e = np.einsum('omj,mji->omij',
                                layers.output_weight.reshape(n_out, k, h_last),
                                layers.hidden_weights[-1])              # (n_out, K, h, h_L)
        self._hidden_t = tuple(w.transpose(0, 2, 1).copy()
                               for w in layers.hidden_weights[:-1])      # (K, h_l, h_l+1)
        self._w1_t = w_first.T.copy()                                    # (n_in, K·h1)
        self._one_hidden = tuple(
            (w, b, (k, w.shape[2], 1), (k, w.shape[2], n_in))
            for w, b in zip(layers.hidden_weights, layers.hidden_biases))

    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return self._n_in

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return self._n_out

    def evaluate_one(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (n_out,) and Jacobian (n_out, n_in) at one input vector x (n_in,)."""
        lay, act, n_in = self.layers, self._act, self._n_in
        h, d = act(lay.first_weight @ x + lay.first_bias)                # (K·h1,)
        if not self._one_hidden:
            jac = (self._c1 @ d).reshape(self._n_out, n_in)
            return lay.output_weight @ h + lay.output_bias + lay.linear @ x, jac + lay.linear
        # p: tangent pre-activations of the next layer, (K·h2, n_in).
        p = (self._c1 @ d.reshape(self._col1)).reshape(-1, n_in)
        w, b, col, _ = self._one_hidden[0]
        z = (w @ h.reshape(col)).reshape(-1) + b
        for w, b, col, tangent in self._one_hidden[1:]:
            h, d = act(z)
            p *= d[:, None]
            z = (w @ h.reshape(col)).reshape(-1) + b
            p = (w @ p.reshape(tangent)).reshape(-1, n_in)
        h, d = act(z)
        p *= d[:, None]
        return (lay.output_weight @ h + lay.output_bias + lay.linear @ x,
                lay.output_weight @ p + lay.linear)

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (N, n_out) and Jacobians (N, n_out, n_in) at inputs x (N, n_in)."""
        x = np.asarray(x, dtype=self.dtype)
        n = x.shape[0]
        xa = np.empty((self._n_in + 1, n), dtype=self.dtype)            # [x^T; 1]
        xa[:-1] = x.T
        xa[-1] = 1.0
        yt = np.empty((self._n_out, n), dtype=self.dtype)
        jac = np.empty((n, self._n_out, self._n_in), dtype=self.dtype)
        buffers, size = None, 0
        for start in range(0, n, self.chunk):
            stop = min(n, start + self.chunk)
            if buffers is None or size != stop - start:
                buffers, size = self._buffers(stop - start), stop - start
            self._evaluate_chunk(xa[:, start:stop], *buffers, yt[:, start:stop],
                                 jac[start:stop])
        return yt.T + self._bias_out + x @ self._linear_t, jac

    def _buffers(self, c: int) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
        """Work arrays for chunks of c samples: units, adjoints and the transposed Jacobian.

        Per hidden layer l a buffer (K, h_l + 1, c) for its values, last row ones (the bias);
        per hidden layer but the last an adjoint buffer (n_out, K, h_l, c); (n_out, n_in, c).
        """
        units = [np.empty((self._k, h + 1, c), dtype=self.dtype) for h in self._widths]
        for u in units:
            u[:, -1] = 1.0
        adjoints = [np.empty((self._n_out, self._k, h, c), dtype=self.dtype)
                    for h in self._widths[:-1]]
        return units, adjoints, np.empty((self._n_out, self._n_in, c), dtype=self.dtype)

    def _evaluate_chunk(self, xa: np.ndarray, units: list[np.ndarray],
                        adjoints: list[np.ndarray], jt: np.ndarray, yt: np.ndarray,
                        jac: np.ndarray) -> None:
        """One chunk of c samples on columns: xa (n_in + 1, c) -> yt (n_out, c), jac (c, ...).

        Values go forward layer by layer, units on rows, keeping every σ'(z_l); the biases
        ride in the products as a column of the weights times the ones row of ``xa`` and of
        each of the ``units`` buffers. The Jacobian then goes backward from the outputs,
        J = Σ_members W_out·D_L·W_L·…·D_1·W_1 (D_l = diag σ'(z_l)) multiplied from the left:
        n_out (3) directions cross every hidden-to-hidden layer instead of the n_in (5) of the
        single-sample forward pass, which is most of the arithmetic. Each step is one matrix
        product per (output, member) over the chunk's samples, and each scaling by σ'(z_l) one
        contiguous pass broadcast over the outputs.
        """
        c = xa.shape[1]
        z = units[0][:, :-1]                                             # (K, h1, c)
        slopes = [self._act(np.matmul(self._w1a, xa, out=z))[1]]         # σ'(z_l), (K, h_l, c)
        for layer, w in enumerate(self._hidden_a):
            z = units[layer + 1][:, :-1]
            slopes.append(self._act(np.matmul(w, units[layer], out=z))[1])
        np.matmul(self._wo_a, units[-1].reshape(-1, c), out=yt)
        if not self._hidden_a:
            jt = (self._c1 @ slopes[0].reshape(-1, c)).reshape(jt.shape)  # (n_out·n_in, c)
        else:
            g = np.matmul(self._e, slopes[-1], out=adjoints[-1])         # (n_out, K, h, c)
            for layer in range(len(self._hidden_t), 0, -1):
                g *= slopes[layer]
                g = np.matmul(self._hidden_t[layer - 1], g, out=adjoints[layer - 1])
            g *= slopes[0]
            np.matmul(self._w1_t, g.reshape(self._n_out, -1, c), out=jt)  # (n_out, n_in, c)
        np.add(jt.transpose(2, 0, 1), self._linear, out=jac)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Values (N, n_out) at inputs x (N, n_in), without derivatives."""
        x = np.asarray(x, dtype=self.dtype)
        h = self._act(x @ self._w1t + self._b1)[0]
        for w_t, b in zip(self._wt, self._b):
            h = self._act(h @ w_t + b)[0]
        return (h @ self._wot).sum(axis=0) + self._bias_out + x @ self._linear_t
