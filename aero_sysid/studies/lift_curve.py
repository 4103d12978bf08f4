"""The paper's HPN demonstration (§4.1): learn a lift curve CL(α) and read off ∂CL/∂α.

The truth is piecewise parabolic in α (degrees) on [0°, 20°]: a gently curving attached-flow
region, a parabolic rounding into stall at 15° (slope zero, CL_max), and a simple post-stall
region whose slope jumps to −0.06 per degree at the stall — a kink. Fifty evenly spaced samples
train the network (input ``alpha`` in rad, output ``CL``) for a few iteration counts and to
convergence; the forward-mode derivative is compared with the exact slope. Slope errors are
measured with ±0.5° around the kink left out, where no smooth model can follow a jump.
"""

from dataclasses import dataclass, replace
from typing import Optional, Sequence

import numpy as np

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.sampling.samples import SampleSet

ALPHA_MIN_DEG, ALPHA_MAX_DEG = 0.0, 20.0
STALL_DEG = 15.0            # the kink
KINK_EXCLUSION_DEG = 0.5
# Attached flow: CL = 0.2 + 0.1 α − 0.001 α² (α in degrees) up to 8°.
_C0, _A, _P, _JOIN = 0.2, 0.1, -0.001, 8.0
_CL_JOIN = _C0 + _A * _JOIN + _P * _JOIN ** 2
_SLOPE_JOIN = _A + 2 * _P * _JOIN
CL_MAX = _CL_JOIN + _SLOPE_JOIN * (STALL_DEG - _JOIN) / 2
_POST_SLOPE, _POST_CURVE = -0.06, 0.004       # per degree, per degree² after the stall
PEAK_SLOPE_PER_RAD = _A * 180.0 / np.pi       # the steepest slope, at α = 0
POLYNOMIAL_DEGREE = 4
DEFAULT_ITERATIONS = (0, 100, 200, 500)


def lift_coefficient(alpha_deg: np.ndarray) -> np.ndarray:
    """Exact CL at angles of attack in degrees."""
    a = np.asarray(alpha_deg, dtype=float)
    d, e = a - _JOIN, a - STALL_DEG
    attached = _C0 + _A * a + _P * a * a
    rounding = _CL_JOIN + _SLOPE_JOIN * d - _SLOPE_JOIN / (2 * (STALL_DEG - _JOIN)) * d * d
    stalled = CL_MAX + _POST_SLOPE * e + _POST_CURVE * e * e
    return np.where(a <= _JOIN, attached, np.where(a <= STALL_DEG, rounding, stalled))


def lift_slope(alpha_deg: np.ndarray) -> np.ndarray:
    """Exact ∂CL/∂α in 1/rad at angles of attack in degrees (the post-stall side at 15°)."""
    a = np.asarray(alpha_deg, dtype=float)
    d, e = a - _JOIN, a - STALL_DEG
    per_deg = np.where(a <= _JOIN, _A + 2 * _P * a,
                       np.where(a <= STALL_DEG,
                                _SLOPE_JOIN * (1 - d / (STALL_DEG - _JOIN)),
                                _POST_SLOPE + 2 * _POST_CURVE * e))
    return per_deg * 180.0 / np.pi


def training_samples(n: int = 50) -> SampleSet:
    """Evenly spaced, noise-free samples of the lift curve (input alpha in rad)."""
    alpha_deg = np.linspace(ALPHA_MIN_DEG, ALPHA_MAX_DEG, n)
    return SampleSet(np.arange(n, dtype=float), np.radians(alpha_deg)[:, None],
                     lift_coefficient(alpha_deg)[:, None], ('alpha',), ('CL',))


def default_config(seed: int = 0) -> TrainingConfig:
    """The network of the demonstration: one member, full batch, no held-out data."""
    return TrainingConfig(hidden=(16, 16), activation='tanh', ensemble=1, weight_decay=0.0,
                          linear_decay=0.0, learning_rate=1e-2, validation_fraction=0.0,
                          patience=None, seed=seed)


@dataclass(frozen=True)
class LiftCurveRow:
    """Errors of one fit on a fine α grid: CL RMS, and ∂CL/∂α RMS (1/rad, kink excluded)."""

    label: str
    iterations: Optional[int]
    cl_rms: float
    slope_rms: float

    @property
    def cl_rms_percent(self) -> float:
        """CL RMS error as a percentage of CL_max."""
        return 100.0 * self.cl_rms / CL_MAX

    @property
    def slope_rms_percent(self) -> float:
        """Slope RMS error as a percentage of the peak slope."""
        return 100.0 * self.slope_rms / PEAK_SLOPE_PER_RAD


@dataclass(frozen=True)
class LiftCurveResult:
    """Rows of the table and the curves behind the figures (on ``grid_deg``)."""

    rows: tuple[LiftCurveRow, ...]
    grid_deg: np.ndarray
    cl: dict[str, np.ndarray]
    slope: dict[str, np.ndarray]
    train_alpha_deg: np.ndarray
    train_cl: np.ndarray


def _errors(grid_deg: np.ndarray, cl: np.ndarray, slope: np.ndarray) -> tuple[float, float]:
    keep = np.abs(grid_deg - STALL_DEG) > KINK_EXCLUSION_DEG
    cl_rms = float(np.sqrt(np.mean((cl - lift_coefficient(grid_deg)) ** 2)))
    slope_rms = float(np.sqrt(np.mean((slope[keep] - lift_slope(grid_deg[keep])) ** 2)))
    return cl_rms, slope_rms


def run_lift_curve(iterations: Sequence[int] = DEFAULT_ITERATIONS, *,
                   converged_iterations: int = 4000, polish_iterations: int = 500,
                   n_samples: int = 50, grid_points: int = 2001,
                   config: Optional[TrainingConfig] = None) -> LiftCurveResult:
    """Train for each iteration count and to convergence; compare with OLS fits.

    "Converged" is ``converged_iterations`` Adam steps then ``polish_iterations`` of L-BFGS.
    One training iteration is one full-batch optimiser step.
    """
    base = config or default_config()
    samples = training_samples(n_samples)
    grid = np.linspace(ALPHA_MIN_DEG, ALPHA_MAX_DEG, grid_points)
    x_grid = np.radians(grid)[:, None]
    rows, cls, slopes = [], {}, {}

    def add(label: str, its: Optional[int], cl: np.ndarray, slope: np.ndarray) -> None:
        rows.append(LiftCurveRow(label, its, *_errors(grid, cl, slope)))
        cls[label], slopes[label] = cl, slope

    runs = [(f'{n} iterations', n, replace(base, max_epochs=n, lbfgs_polish=0))
            for n in iterations]
    runs.append(('converged', converged_iterations + polish_iterations,
                 replace(base, max_epochs=converged_iterations,
                         lbfgs_polish=polish_iterations)))
    for label, its, cfg in runs:
        model, _ = fit_model(samples, cfg)
        y, jac = model.evaluate(x_grid)
        add(label, its, y[:, 0], jac[:, 0, 0])
    ols = OlsModel.fit(samples)
    add('OLS linear', None, ols.predict(x_grid)[:, 0], ols.jacobian(x_grid)[:, 0, 0])
    a = samples.inputs[:, 0]
    powers = np.arange(POLYNOMIAL_DEGREE + 1)
    coef = np.linalg.lstsq(a[:, None] ** powers, samples.coefficients[:, 0], rcond=None)[0]
    g = x_grid[:, 0]
    add(f'OLS polynomial (degree {POLYNOMIAL_DEGREE})', None, (g[:, None] ** powers) @ coef,
        (g[:, None] ** (powers[1:] - 1)) @ (coef[1:] * powers[1:]))
    return LiftCurveResult(tuple(rows), grid, cls, slopes, np.degrees(samples.inputs[:, 0]),
                           samples.coefficients[:, 0])


def format_table(result: LiftCurveResult) -> str:
    """The results as a fixed-width text table."""
    lines = [f'{"fit":<28} {"CL RMS":>9} {"% CL_max":>9} {"dCL/da RMS":>11} {"% peak":>7}',
             f'{"":<28} {"":>9} {"":>9} {"(1/rad)":>11} {"":>7}']
    for r in result.rows:
        lines.append(f'{r.label:<28} {r.cl_rms:9.5f} {r.cl_rms_percent:9.2f} '
                     f'{r.slope_rms:11.4f} {r.slope_rms_percent:7.2f}')
    lines.append(f'CL_max = {CL_MAX:.3f}; peak slope = {PEAK_SLOPE_PER_RAD:.3f}/rad; slope '
                 f'errors exclude |α − {STALL_DEG:g}°| <= {KINK_EXCLUSION_DEG:g}°.')
    return '\n'.join(lines)


def result_to_dict(result: LiftCurveResult) -> dict:
    """JSON-able summary: the rows with their targets."""
    return {'cl_max': CL_MAX, 'peak_slope_per_rad': PEAK_SLOPE_PER_RAD,
            'stall_deg': STALL_DEG, 'kink_exclusion_deg': KINK_EXCLUSION_DEG,
            'n_samples': int(len(result.train_cl)),
            'rows': [{'label': r.label, 'iterations': r.iterations, 'cl_rms': r.cl_rms,
                      'cl_rms_percent_of_cl_max': r.cl_rms_percent,
                      'slope_rms_per_rad': r.slope_rms,
                      'slope_rms_percent_of_peak': r.slope_rms_percent} for r in result.rows]}
