"""Smoothed differentiation and smoothing of sampled signals: Savitzky–Golay local polynomials.

The derivative at a sample is the slope of the least-squares polynomial of degree ``order``
fitted to ``window`` consecutive samples (their actual stamps, so dropped samples and jitter are
handled exactly; on a uniform grid this is the classic Savitzky–Golay filter).

Two window placements:

* ``'centred'``: the sample sits in the middle of its window (off-centre only within
  ``(window - 1) / 2`` samples of a segment's ends). Lowest noise and error; the derivative of a
  sample is known ``(window - 1) / 2`` sample periods after it (the delay: 50 ms for window 11
  at 100 Hz; for offline replay).
* ``'causal'``: the sample is the newest of its window: no delay, at the cost of noise (3.3x
  the centred noise for window 11, order 3; see :func:`noise_gain`) and of a larger truncation
  error. Chosen over a short-delay variant because live use wants the present state, and the
  one-sided fit is still exact for polynomials up to ``order``: its error is noise, which has
  zero mean and which training over many samples averages out.

:func:`differentiate` works on whole arrays; :class:`StreamingDifferentiator` on one sample at a
time. Both call :func:`derivative_weights`, so they agree to rounding. :func:`smooth` (offline)
replaces each sample by the centred polynomial's value at its stamp (any spacing too).
"""

from collections import deque
from typing import Any, Callable, Generic, NamedTuple, TypeVar

import numpy as np

MODES = ('causal', 'centred')
WEIGHT_CACHE = 1024  # distinct window shapes remembered by a StreamingDifferentiator

P = TypeVar('P')


def _fit_rows(offsets: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares polynomial's coefficient rows (..., order + 1, W) in offset / scale."""
    offsets = np.asarray(offsets, dtype=float)
    scale = np.max(np.abs(offsets), axis=-1, keepdims=True)  # conditions the Vandermonde matrix
    vandermonde = (offsets / scale)[..., None] ** np.arange(order + 1)  # (..., W, order + 1)
    return np.linalg.pinv(vandermonde), scale


def derivative_weights(offsets: np.ndarray, order: int) -> np.ndarray:
    """Weights ``w`` (..., W) such that ``w @ y`` is the fitted polynomial's slope at offset 0.

    ``offsets`` (..., W) are the window's sample times minus the evaluation time (s), not all
    zero; the result is in 1/s. Exact for any polynomial of degree <= ``order``.
    """
    rows, scale = _fit_rows(offsets, order)
    return rows[..., 1, :] / scale


def value_weights(offsets: np.ndarray, order: int) -> np.ndarray:
    """Weights ``w`` (..., W) such that ``w @ y`` is the fitted polynomial's value at offset 0.

    ``offsets`` as :func:`derivative_weights`. Exact for any polynomial of degree <= ``order``.
    """
    return _fit_rows(offsets, order)[0][..., 0, :]


def window_starts(n: int, window: int, mode: str) -> np.ndarray:
    """First index (n,) of each sample's window in a segment of ``n`` samples; -1: no window."""
    i = np.arange(n)
    if n < window:
        return np.full(n, -1)
    if mode == 'centred':
        return np.clip(i - (window - 1) // 2, 0, n - window)
    if mode == 'causal':
        return np.where(i >= window - 1, i - window + 1, -1)
    raise ValueError(f'unknown differentiator mode {mode!r} (expected one of {", ".join(MODES)})')


FIT_CHUNK = 16384   # samples whose window fits are solved in one batch (bounds the memory)


def _windowed(stamps: np.ndarray, values: np.ndarray, window: int, mode: str,
              weights: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``weights(offsets) @ window values`` at every sample with a window (NaN elsewhere)."""
    stamps = np.asarray(stamps, dtype=float)
    values = np.asarray(values, dtype=float)
    starts = window_starts(len(stamps), window, mode)
    out = np.full(values.shape, np.nan)
    have = np.flatnonzero(starts >= 0)
    for lo in range(0, have.size, FIT_CHUNK):
        rows = have[lo:lo + FIT_CHUNK]
        index = starts[rows, None] + np.arange(window)                # (M, W)
        w = weights(stamps[index] - stamps[rows, None])
        out[rows] = np.einsum('mw,mw...->m...', w, values[index])
    return out


def differentiate(stamps: np.ndarray, values: np.ndarray, window: int, order: int,
                  mode: str = 'centred') -> np.ndarray:
    """Derivative (N, ...) of ``values`` (N, ...) sampled at increasing ``stamps`` (N,) in s.

    One contiguous segment. Samples without a window (causal warm-up, or a segment shorter than
    ``window``) are NaN.
    """
    return _windowed(stamps, values, window, mode, lambda t: derivative_weights(t, order))


def smooth(stamps: np.ndarray, values: np.ndarray, window: int, order: int) -> np.ndarray:
    """Zero-phase smoothing (N, ...) of ``values`` (N, ...) sampled at increasing ``stamps`` (s).

    One contiguous segment: each sample becomes the value at its own stamp of the polynomial of
    degree ``order`` fitted to the ``window`` samples around it (centred; off-centre within
    ``(window - 1) / 2`` samples of the ends), on the actual stamps. A segment shorter than
    ``window`` is returned unchanged. Polynomials up to ``order`` pass exactly; white noise
    leaves with the 2-norm of the weights (0.46 of its std for window 11, order 3).
    """
    if len(stamps) < window:
        return np.array(values, dtype=float)
    return _windowed(stamps, values, window, 'centred', lambda t: value_weights(t, order))


def odd_window(span: float, period: float, order: int) -> int:
    """The odd number of samples ``period`` s apart spanning ``span`` s, at least ``order + 2``."""
    half = int(round(span / (2.0 * period)))
    return max(2 * half + 1, order + 2 + (order + 1) % 2)


def noise_gain(window: int, order: int, mode: str) -> float:
    """Derivative noise std per unit sample noise std on a uniform grid, times the period.

    White noise of std σ on samples ``dt`` apart gives derivative noise of std
    ``σ · noise_gain / dt``: the 2-norm of the weights at the point each mode evaluates.
    """
    offsets = np.arange(window, dtype=float)
    at = (window - 1) // 2 if mode == 'centred' else window - 1
    return float(np.linalg.norm(derivative_weights(offsets - at, order)))


def smoothing_gain(window: int, order: int) -> float:
    """Smoothed-value noise std per unit sample noise std on a uniform grid (window centre).

    White noise of std σ leaves :func:`smooth` with std ``σ · smoothing_gain``: the 2-norm of
    the centred value weights (0.46 for window 11, order 3).
    """
    offsets = np.arange(window, dtype=float) - (window - 1) // 2
    return float(np.linalg.norm(value_weights(offsets, order)))


def delay_samples(window: int, mode: str) -> int:
    """Sample periods between a sample's arrival and its derivative being known."""
    return (window - 1) // 2 if mode == 'centred' else 0


class _Item(NamedTuple):
    stamp_ns: int
    values: np.ndarray
    payload: Any


class StreamingDifferentiator(Generic[P]):
    """Sample-at-a-time form of :func:`differentiate` over segments of consecutive samples.

    ``push(stamp_ns, values, payload)`` returns ``[(payload, derivative), ...]`` for the samples
    whose window is now complete, in stamp order. A stamp more than ``max_gap_ns`` after the
    previous one ends the segment first (no window spans a gap); so does :meth:`end_segment`.
    Samples that never get a full window are reported to ``on_drop('warmup', detail)``.
    """

    def __init__(self, window: int, order: int, mode: str, max_gap_ns: int,
                 on_drop: Callable[[str, str], None]) -> None:
        if mode not in MODES:
            raise ValueError(f'unknown differentiator mode {mode!r}')
        self.window, self.order, self.mode = window, order, mode
        self.max_gap_ns = int(max_gap_ns)
        self.lag = delay_samples(window, mode)
        self._on_drop = on_drop
        self._items: deque[_Item] = deque(maxlen=window)
        self._count = 0  # samples in the current segment
        self._weights: dict[tuple[int, tuple[int, ...]], np.ndarray] = {}

    def push(self, stamp_ns: int, values: np.ndarray,
             payload: P) -> list[tuple[P, np.ndarray]]:
        """Add one sample; return the samples whose derivative is now known."""
        out: list[tuple[P, np.ndarray]] = []
        if self._items and stamp_ns - self._items[-1].stamp_ns > self.max_gap_ns:
            out += self.end_segment()
        self._items.append(_Item(stamp_ns, np.asarray(values, dtype=float), payload))
        self._count += 1
        if self.mode == 'causal':
            if self._count >= self.window:
                out += self._evaluate([self.window - 1])
            else:
                self._on_drop('warmup', f'fewer than {self.window} consecutive samples')
        elif self._count == self.window:
            out += self._evaluate(range(self.lag + 1))
        elif self._count > self.window:
            out += self._evaluate([self.lag])
        return out

    def end_segment(self) -> list[tuple[P, np.ndarray]]:
        """Close the segment: emit the samples still waiting for a centred window."""
        out: list[tuple[P, np.ndarray]] = []
        if self.mode == 'centred':
            if self._count >= self.window:
                out = self._evaluate(range(self.lag + 1, self.window))
            else:
                for _ in range(self._count):
                    self._on_drop('warmup', f'segment of {self._count} samples is shorter than '
                                  f'the {self.window}-sample differentiator window')
        self.reset()
        return out

    def reset(self) -> None:
        """Discard the segment without emitting anything."""
        self._items.clear()
        self._count = 0

    def recent_period(self) -> float:
        """Median sample period (s) of the current window; NaN with fewer than two samples."""
        if len(self._items) < 2:
            return float('nan')
        return float(np.median(np.diff([item.stamp_ns for item in self._items]))) * 1e-9

    def _evaluate(self, positions: Any) -> list[tuple[P, np.ndarray]]:
        items = list(self._items)
        stamps = np.array([item.stamp_ns for item in items])
        values = np.stack([item.values for item in items])          # (W, k)
        out = []
        for i in positions:
            key = (i, tuple(stamps - stamps[0]))  # a regular grid repeats the same window
            weights = self._weights.get(key)
            if weights is None:
                if len(self._weights) >= WEIGHT_CACHE:
                    self._weights.clear()
                weights = derivative_weights((stamps - stamps[i]) * 1e-9, self.order)
                self._weights[key] = weights
            out.append((items[i].payload, weights @ values))
        return out
