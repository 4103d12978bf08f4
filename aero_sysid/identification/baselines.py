"""Classical baselines: equation-error least squares, batch and recursive.

``OlsModel`` fits each coefficient with the standard linear model

    C = C_0 + Σ_i C_{x_i} x_i

over the model inputs (weighted by the samples' weights, when present), with parameter standard
errors. Flight-data residuals are coloured (turbulence, filtered sensor noise), and the classical
s²(XᵀX)⁻¹ then understates the uncertainty, often several-fold; by default the errors carry the
correction of Morelli & Klein (1997): Cov θ = D [Σ_i Σ_j x_i R_vv(i−j) x_jᵀ] D with D = (XᵀX)⁻¹
and R_vv the residual autocorrelation, summed over lags up to where it has decayed into noise.
Samples must be in time order at a uniform rate for that correction to mean anything.

``RecursiveLeastSquares`` is the classical real-time estimator (exponential forgetting), and
``RlsEstimator`` runs it on named model inputs and coefficients.
"""

from typing import Optional, Sequence

import numpy as np

from aero_sysid.sampling.samples import SampleSet

BIAS = 'bias'


class OlsModel:
    """Per-coefficient linear model C = C_0 + Σ C_x x fitted by (weighted) least squares.

    ``theta``: (n_out, 1 + n_in), columns bias then the inputs; ``covariance``:
    (n_out, 1 + n_in, 1 + n_in); ``residual_std``: (n_out,).
    """

    def __init__(self, input_names: Sequence[str], output_names: Sequence[str],
                 theta: np.ndarray, covariance: np.ndarray, residual_std: np.ndarray) -> None:
        self.input_names = tuple(input_names)
        self.output_names = tuple(output_names)
        self.theta = np.asarray(theta, dtype=float)
        self.covariance = np.asarray(covariance, dtype=float)
        self.residual_std = np.asarray(residual_std, dtype=float)

    @classmethod
    def fit(cls, samples: SampleSet, *, coloured: bool = True,
            max_lag: Optional[int] = None) -> 'OlsModel':
        """Fit every coefficient of ``samples`` on all its inputs.

        ``coloured``: correct the standard errors for autocorrelated residuals; ``max_lag``:
        the largest residual lag summed (default: twice the lag at which the residual
        autocorrelation first drops below its 2/√N noise level).

        Raises:
            ValueError: fewer samples than parameters, non-finite values, or collinear inputs.

        """
        x = np.asarray(samples.inputs, dtype=float)
        y = np.asarray(samples.coefficients, dtype=float)
        n, p = x.shape[0], x.shape[1] + 1
        if n <= p:
            raise ValueError(f'OLS needs more than {p} samples, got {n}')
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError('OLS samples contain non-finite values')
        w = np.ones(n) if samples.weights is None else np.asarray(samples.weights, dtype=float)
        regressors = np.column_stack([np.ones(n), x])                 # (N, p)
        rw = regressors * w[:, None]
        info = regressors.T @ rw                                      # XᵀWX, (p, p)
        # Collinearity is judged on the information matrix with unit diagonal: unscaled, the
        # inputs' units alone (q̂ ~ 1e-4 beside V ~ 100 m/s) put its condition above 1e12.
        scale = np.sqrt(np.diag(info))
        if not np.all(scale > 0.0):
            raise ValueError('OLS regressors are collinear (an input is constant or a copy)')
        unit = info / np.outer(scale, scale)
        if np.linalg.cond(unit) > 1e12:
            raise ValueError('OLS regressors are collinear (an input is constant or a copy)')
        d = np.linalg.inv(unit) / np.outer(scale, scale)
        theta = (d @ (rw.T @ y)).T                                    # (n_out, p)
        resid = y - regressors @ theta.T                              # (N, n_out)
        dof = n - p
        cov = np.empty((y.shape[1], p, p))
        std = np.sqrt(np.sum(w[:, None] * resid ** 2, axis=0) / np.sum(w) * n / dof)
        for j in range(y.shape[1]):
            classical = d * (np.sum(w * resid[:, j] ** 2) / dof)
            cov[j] = classical
            if coloured:
                corrected = _coloured_covariance(rw, resid[:, j], d, dof, max_lag)
                if np.all(np.diag(corrected) > 0):
                    cov[j] = corrected
        return cls(samples.input_names, samples.coefficient_names, theta, cov, std)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Column names of ``theta``: 'bias' then the inputs."""
        return (BIAS,) + self.input_names

    @property
    def parameters(self) -> dict[str, dict[str, float]]:
        """Estimates by coefficient then term, e.g. ``parameters['Cm']['alpha']`` = Cm_α."""
        return {c: dict(zip(self.parameter_names, map(float, row)))
                for c, row in zip(self.output_names, self.theta)}

    @property
    def standard_errors(self) -> dict[str, dict[str, float]]:
        """Standard errors, keyed like :attr:`parameters`."""
        return {c: dict(zip(self.parameter_names, map(float, np.sqrt(np.diag(cov)))))
                for c, cov in zip(self.output_names, self.covariance)}

    def shifted(self, shift: np.ndarray, centre: np.ndarray) -> 'OlsModel':
        """The model plus shift (x − centre): the slopes moved by ``shift`` (n_out, n_in).

        The coefficients at ``centre`` (n_in,) are unchanged; covariance and residuals are kept.
        """
        theta = self.theta.copy()
        theta[:, 1:] += shift
        theta[:, 0] -= shift @ centre
        return OlsModel(self.input_names, self.output_names, theta, self.covariance,
                        self.residual_std)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Coefficients (N, n_out) at inputs x (N, n_in)."""
        x = np.asarray(x, dtype=float)
        return self.theta[:, 0] + x @ self.theta[:, 1:].T

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Derivatives (N, n_out, n_in): the constant slopes, repeated per sample."""
        n = np.asarray(x).shape[0]
        return np.broadcast_to(self.theta[:, 1:], (n,) + self.theta[:, 1:].shape).copy()


def _residual_autocovariance(v: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased estimate R(k) = (1/N) Σ v_i v_{i+k}, k = 0..max_lag."""
    n = len(v)
    return np.array([v[:n - k] @ v[k:] / n for k in range(max_lag + 1)])


def _coloured_covariance(rw: np.ndarray, v: np.ndarray, d: np.ndarray, dof: int,
                         max_lag: Optional[int]) -> np.ndarray:
    """Morelli–Klein parameter covariance D [Σ_ij x_i R(i−j) x_jᵀ] D for residuals v (N,)."""
    n = len(v)
    if max_lag is None:
        r = _residual_autocovariance(v, min(n - 1, max(10, n // 4)))
        below = np.flatnonzero(np.abs(r / r[0]) < 2.0 / np.sqrt(n))
        max_lag = int(min(n // 4, 2 * (below[0] if below.size else n // 8)))
    else:
        max_lag = int(min(max_lag, n - 1))
    r = _residual_autocovariance(v, max_lag) * n / dof
    meat = r[0] * (rw.T @ rw)
    for k in range(1, max_lag + 1):
        s = rw[:n - k].T @ rw[k:]
        meat += r[k] * (s + s.T)
    return d @ meat @ d


class RecursiveLeastSquares:
    """Recursive least squares with exponential forgetting for y = θᵀ φ (+ noise).

    ``theta``: (n_params, n_outputs), all outputs sharing the regressors φ and hence one
    covariance matrix ``covariance`` (n_params, n_params), scaled by each output's running noise
    variance ``noise_variance`` (n_outputs,) in :attr:`standard_errors`. ``forgetting`` λ in
    (0, 1]: data ``m`` samples old weigh λ^m (memory ≈ 1/(1 − λ) samples). Forgetting is
    suspended while trace(P) exceeds ``max_trace`` (covariance wind-up under poor excitation).
    """

    def __init__(self, n_params: int, n_outputs: int = 1, *, forgetting: float = 0.995,
                 initial_covariance: float = 1e4, max_trace: Optional[float] = None) -> None:
        if n_params < 1 or n_outputs < 1:
            raise ValueError('n_params and n_outputs must be >= 1')
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f'forgetting must be in (0, 1], got {forgetting}')
        if initial_covariance <= 0:
            raise ValueError('initial_covariance must be > 0')
        self.forgetting = float(forgetting)
        self.theta = np.zeros((n_params, n_outputs))
        self.covariance = np.eye(n_params) * float(initial_covariance)
        self.noise_variance = np.zeros(n_outputs)
        self.max_trace = (float(max_trace) if max_trace is not None
                          else 10.0 * n_params * float(initial_covariance))
        self.count = 0

    def update(self, phi: np.ndarray, y: np.ndarray, weight: float = 1.0) -> np.ndarray:
        """Take one sample: regressors φ (n_params,), outputs y (n_outputs,); returns theta."""
        phi = np.asarray(phi, dtype=float)
        y = np.asarray(y, dtype=float).reshape(-1)
        lam, p = self.forgetting, self.covariance
        p_phi = p @ phi
        denom = lam / weight + phi @ p_phi if weight > 0 else np.inf
        if not np.isfinite(denom):
            return self.theta
        gain = p_phi / denom
        error = y - phi @ self.theta                                  # a-priori residual
        self.theta = self.theta + np.outer(gain, error)
        p = p - np.outer(gain, p_phi)
        if np.trace(p) < self.max_trace:
            p = p / lam
        self.covariance = 0.5 * (p + p.T)
        post = error * lam / weight / denom                           # a-posteriori residual
        self.count += 1
        a = min(lam, 1.0 - 1.0 / self.count)        # running mean, then exponential
        self.noise_variance = a * self.noise_variance + (1.0 - a) * post * error
        return self.theta

    @property
    def standard_errors(self) -> np.ndarray:
        """(n_params, n_outputs): sqrt(diag P · σ²) per output."""
        return np.sqrt(np.outer(np.diag(self.covariance), np.maximum(self.noise_variance, 0.0)))


class RlsEstimator:
    """Real-time linear-model derivative estimates for named inputs and coefficients.

    Regressors are [1, x]; ``jacobian()`` (n_out, n_in) is the current slope estimate, i.e. the
    classical counterpart of the network's derivatives.
    """

    def __init__(self, input_names: Sequence[str], output_names: Sequence[str], *,
                 forgetting: float = 0.995, initial_covariance: float = 1e4) -> None:
        self.input_names = tuple(input_names)
        self.output_names = tuple(output_names)
        self.rls = RecursiveLeastSquares(len(self.input_names) + 1, len(self.output_names),
                                         forgetting=forgetting,
                                         initial_covariance=initial_covariance)
        self._phi = np.ones(len(self.input_names) + 1)

    def update(self, x: np.ndarray, y: np.ndarray, weight: float = 1.0) -> None:
        """Take one sample: inputs x (n_in,), coefficients y (n_out,)."""
        self._phi[1:] = x
        self.rls.update(self._phi, y, weight)

    def run(self, samples: SampleSet) -> np.ndarray:
        """Update with every sample in order; returns the Jacobian after each, (N, n_out, n_in)."""
        s = samples.select(self.input_names, self.output_names)
        w = np.ones(len(s)) if s.weights is None else s.weights
        out = np.empty((len(s), len(self.output_names), len(self.input_names)))
        for i in range(len(s)):
            self.update(s.inputs[i], s.coefficients[i], float(w[i]))
            out[i] = self.rls.theta[1:].T
        return out

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Coefficients (N, n_out) at inputs x (N, n_in) from the current estimate."""
        return self.rls.theta[0] + np.asarray(x, dtype=float) @ self.rls.theta[1:]

    def jacobian(self) -> np.ndarray:
        """Current derivative estimate (n_out, n_in)."""
        return self.rls.theta[1:].T.copy()

    @property
    def parameters(self) -> dict[str, dict[str, float]]:
        """Current estimates by coefficient then term ('bias' or an input name)."""
        names = (BIAS,) + self.input_names
        return {c: dict(zip(names, map(float, self.rls.theta[:, j])))
                for j, c in enumerate(self.output_names)}

    @property
    def standard_errors(self) -> dict[str, dict[str, float]]:
        """Current standard errors, keyed like :attr:`parameters`."""
        names = (BIAS,) + self.input_names
        se = self.rls.standard_errors
        return {c: dict(zip(names, map(float, se[:, j])))
                for j, c in enumerate(self.output_names)}
