"""Dryden turbulence, MIL-F-8785C low-altitude form: gust velocities from forming filters.

Linear gust components (u_g along the flight path, v_g to its right, w_g down; m/s) come from
white noise through the forming filters of MIL-F-8785C (the form MIL-HDBK-1797 also gives)::

    H_u(s) = σ_u √(2L_u/(πV)) / (1 + (L_u/V) s)
    H_v(s) = σ_v √(L_v/(πV)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²      (w likewise)

driven by white noise of intensity π, which gives each component the variance σ². Low-altitude
scales (h in ft, 10 ≤ h ≤ 1000): L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
σ_w = 0.1 W₂₀, σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4, with the wind speed at 20 ft W₂₀ =
15 kt (light) or 30 kt (moderate). The filters are frozen at the nominal airspeed and height
(Taylor's frozen field). No rotational gusts: the bag's ``air_velocity`` then carries everything
the air-relative model inputs depend on.

The white noise first passes a two-pole low-pass (two first-order lags) with cut-off πV/b (b the
wing span): gusts shorter than about twice the span average out over the aircraft. It leaves σ
within a fraction of a percent (the Dryden bandwidth V/L is two decades lower) but makes the
gust velocity twice continuously differentiable, so the α̇ the lift responds to is smooth
enough to be recovered by differentiating sampled data.

The noise is held over each integration step and the filters are discretised exactly for that
input, so the gust velocity and its rate are exact at every Runge–Kutta stage time.
"""

from dataclasses import dataclass
import math

import numpy as np

from aero_sysid.errors import ConfigError

KNOT = 0.514444            # m/s
FOOT = 0.3048              # m
WIND_AT_20_FT = {'none': 0.0, 'light': 15.0 * KNOT, 'moderate': 30.0 * KNOT}   # m/s
TURBULENCE_LEVELS = tuple(WIND_AT_20_FT)
NOISE_INTENSITY = math.pi


@dataclass(frozen=True)
class GustHistory:
    """Gust velocity on a half-step grid and its rate at each RK4 stage (gust axes, SI).

    ``velocity`` (2N+1, 3): at t_k (even rows) and t_k + dt/2 (odd rows); ``rate`` (N, 3, 3):
    ``rate[k, stage]`` at the start, midpoint and end of step k, with step k's noise held.
    """

    velocity: np.ndarray
    rate: np.ndarray


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small, well-scaled m)."""
    squarings = max(0, int(math.ceil(math.log2(max(np.abs(m).sum(axis=1).max(), 1e-300)))) + 1)
    scaled = m / 2.0 ** squarings
    result, term = np.eye(m.shape[0]), np.eye(m.shape[0])
    for k in range(1, 18):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _discretise(a: np.ndarray, b: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact transition Φ and held-input matrix Γ of ẋ = a x + b n over ``tau`` s."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b
    e = _expm(aug * tau)
    return e[:n, :n], e[:n, n:]


@dataclass(frozen=True)
class DrydenTurbulence:
    """Dryden gust model at one flight condition: σ (m/s) and scale length L (m) per axis."""

    sigma: tuple[float, float, float]
    length: tuple[float, float, float]
    airspeed: float
    cutoff: float          # rad/s, of each pole of the size low-pass

    @classmethod
    def at(cls, level: str, airspeed: float, height: float, span: float) -> 'DrydenTurbulence':
        """The MIL-F-8785C low-altitude model for ``level`` at one flight condition.

        ``airspeed`` in m/s, ``height`` above ground in m, ``span`` the wing span in m.
        """
        if level not in WIND_AT_20_FT:
            raise ConfigError(f'turbulence level {level!r} unknown (choose from '
                              f'{", ".join(TURBULENCE_LEVELS)})')
        h = min(max(height / FOOT, 10.0), 1000.0)
        factor = 0.177 + 0.000823 * h
        sigma_w = 0.1 * WIND_AT_20_FT[level]
        sigma_uv = sigma_w / factor ** 0.4
        length_uv = h / factor ** 1.2 * FOOT
        return cls((sigma_uv, sigma_uv, sigma_w), (length_uv, length_uv, h * FOOT), airspeed,
                   math.pi * airspeed / span)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forming filters as ẋ = A x + B n, gust = C x.

        11 states: the two-pole size low-pass on each noise input (6), then the Dryden filters,
        1 state for u and 2 each for v and w.
        """
        a, b, c = np.zeros((11, 11)), np.zeros((11, 3)), np.zeros((3, 11))
        for axis in range(3):
            a[axis, axis], b[axis, axis] = -self.cutoff, self.cutoff
            a[3 + axis, 3 + axis], a[3 + axis, axis] = -self.cutoff, self.cutoff
        tau_u = self.length[0] / self.airspeed
        a[6, 6], a[6, 3] = -1.0 / tau_u, 1.0
        gain_u = self.sigma[0] * math.sqrt(2.0 * self.length[0] / (math.pi * self.airspeed))
        c[0, 6] = gain_u / tau_u
        for axis, i in ((1, 7), (2, 9)):
            tau = self.length[axis] / self.airspeed
            gain = self.sigma[axis] * math.sqrt(self.length[axis] / (math.pi * self.airspeed))
            a[i, i + 1], a[i + 1, i], a[i + 1, i + 1] = 1.0, -1.0 / tau ** 2, -2.0 / tau
            a[i + 1, 3 + axis] = 1.0
            c[axis, i], c[axis, i + 1] = gain / tau ** 2, gain * math.sqrt(3.0) / tau
        return a, b, c

    def sample(self, n_steps: int, dt: float, rng: np.random.Generator) -> GustHistory:
        """Gusts over ``n_steps`` steps of ``dt`` s, starting from a stationary random state."""
        a, b, c = self.state_space()
        phi, gamma = _discretise(a, b, dt)
        phi_h, gamma_h = _discretise(a, b, 0.5 * dt)
        noise = rng.standard_normal((n_steps, 3)) * math.sqrt(NOISE_INTENSITY / dt)
        # Stationary covariance of the discrete recursion: P = Φ P Φᵀ + Γ Q Γᵀ.
        q = gamma @ gamma.T * (NOISE_INTENSITY / dt)
        n = phi.shape[0]
        p = np.linalg.solve(np.eye(n * n) - np.kron(phi, phi), q.reshape(-1)).reshape(n, n)
        states = np.empty((n_steps + 1, n))
        root = np.linalg.cholesky(0.5 * (p + p.T) + 1e-18 * np.eye(n))
        states[0] = root @ rng.standard_normal(n)
        for k in range(n_steps):
            states[k + 1] = phi @ states[k] + gamma @ noise[k]
        mid = states[:-1] @ phi_h.T + noise @ gamma_h.T
        velocity = np.empty((2 * n_steps + 1, 3))
        velocity[0::2] = states @ c.T
        velocity[1::2] = mid @ c.T
        held = noise @ b.T
        rate = np.stack([(states[:-1] @ a.T + held) @ c.T, (mid @ a.T + held) @ c.T,
                         (states[1:] @ a.T + held) @ c.T], axis=1)
        return GustHistory(velocity, rate)
