"""Data quality of a recorded flight before fitting: stamps, time windows and excitation.

Pure numpy over arrays a bag gave (:func:`aero_sysid.sampling.rates.topic_stamps`, the samples
of :func:`aero_sysid.sampling.sampler.sample_bag`): per-topic rate, stamp jitter and gaps
(:func:`stream_quality`); the excitation of each model input and whether a flight determines
each derivative (:func:`excitation`); and the time windows (seconds from the bag's start) the
offline commands select (:func:`parse_segment`, :func:`select_segments`).
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages.bagio import open_bag
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.samples import SampleSet

GAP_FACTOR = 1.5       # a step longer than this × the median period is a gap (a lost record)
BAND_POWER = (0.05, 0.95)   # the input's frequency band holds this share of its power
MAX_VIF = 10.0         # variance inflation above this: the input is confounded with the others
MIN_SPREAD = 1e-6      # an input with a smaller std (in its units) is not excited at all


@dataclass(frozen=True)
class StreamQuality:
    """One topic's stamps (times in s; ``start``/``end`` from the bag's start).

    ``period``: median step; ``jitter``: RMS of the steps about it; ``max_step``: the largest;
    ``gaps``: steps over :data:`GAP_FACTOR` periods; ``backward``: steps <= 0.
    """

    count: int
    period: float
    rate: float
    jitter: float
    max_step: float
    gaps: int
    backward: int
    start: float
    end: float


@dataclass(frozen=True)
class Excitation:
    """How well a flight excites its inputs (the samples' inputs, N × n_in).

    Per input: ``spread`` (std, input units), ``minimum``/``maximum``, ``band`` (Hz: the
    frequencies holding :data:`BAND_POWER` of its detrended power) and ``vif`` (variance
    inflation: 1 uncorrelated, large: confounded). ``correlation`` (n_in × n_in),
    ``condition`` (condition number of the standardised regressors with a constant column),
    ``determinable``: per input, whether its derivatives can be separated from the others
    (spread above :data:`MIN_SPREAD` and VIF below :data:`MAX_VIF`).
    """

    names: tuple[str, ...]
    spread: np.ndarray
    minimum: np.ndarray
    maximum: np.ndarray
    band: np.ndarray          # (n_in, 2) Hz
    vif: np.ndarray
    correlation: np.ndarray
    condition: float
    determinable: np.ndarray  # (n_in,) bool


def bag_span(path: 'str | Path') -> tuple[int, int]:
    """The bag's first and last log times (ns), from its metadata."""
    with open_bag(path) as reader:
        return int(reader.start_time), int(reader.end_time)


def stream_quality(stamps_ns: np.ndarray, bag_start_ns: int) -> StreamQuality:
    """The :class:`StreamQuality` of one topic's stamps (ns, in arrival order)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    steps = np.diff(stamps) / NS_PER_S
    forward = steps[steps > 0]
    period = float(np.median(forward)) if forward.size else math.nan
    jitter = float(np.sqrt(np.mean((forward - period) ** 2))) if forward.size else math.nan
    return StreamQuality(
        count=int(stamps.size), period=period, rate=1.0 / period if period > 0 else math.nan,
        jitter=jitter, max_step=float(forward.max()) if forward.size else math.nan,
        gaps=int(np.sum(forward > GAP_FACTOR * period)) if forward.size else 0,
        backward=int(np.sum(steps <= 0)),
        start=float((stamps.min() - bag_start_ns) / NS_PER_S) if stamps.size else math.nan,
        end=float((stamps.max() - bag_start_ns) / NS_PER_S) if stamps.size else math.nan)


def _band(stamps: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    """Frequency band (Hz) of ``values`` sampled at ``stamps`` (s), on a uniform resampling."""
    period = float(np.median(np.diff(stamps))) if stamps.size > 1 else 0.0
    if not period > 0 or stamps.size < 8:
        return math.nan, math.nan
    grid = np.arange(stamps[0], stamps[-1], period)
    signal = np.interp(grid, stamps, values)
    signal = signal - np.polyval(np.polyfit(grid - grid[0], signal, 1), grid - grid[0])
    power = np.abs(np.fft.rfft(signal)) ** 2
    power[0] = 0.0
    total = power.sum()
    if not total > 0:
        return math.nan, math.nan
    share = np.cumsum(power) / total
    freqs = np.fft.rfftfreq(grid.size, period)
    at = np.minimum(np.searchsorted(share, BAND_POWER), freqs.size - 1)
    return float(freqs[at[0]]), float(freqs[at[1]])


def excitation(samples: SampleSet) -> Excitation:
    """The :class:`Excitation` of the samples' inputs."""
    x = np.asarray(samples.inputs, dtype=float)
    spread = x.std(axis=0)
    excited = spread > MIN_SPREAD
    n_in = x.shape[1]
    correlation = np.full((n_in, n_in), np.nan)
    vif = np.full(n_in, np.inf)
    condition = math.inf
    z = (x[:, excited] - x[:, excited].mean(axis=0)) / spread[excited]
    if z.shape[1]:
        r = np.corrcoef(z, rowvar=False).reshape(z.shape[1], z.shape[1])
        correlation[np.ix_(excited, excited)] = r
        vif[excited] = np.diag(np.linalg.pinv(r))
        design = np.column_stack([np.ones(len(z)), z])
        condition = float(np.linalg.cond(design))
    stamps = np.asarray(samples.stamps, dtype=float)
    band = np.array([_band(stamps, x[:, j]) for j in range(n_in)]).reshape(n_in, 2)
    return Excitation(tuple(samples.input_names), spread, x.min(axis=0), x.max(axis=0), band,
                      vif, correlation, condition, excited & (vif < MAX_VIF))


def parse_segment(text: str) -> tuple[float, float]:
    """``START:END`` (s from the bag's start; either may be empty: the bag's start or end)."""
    start, sep, end = text.partition(':')
    try:
        window = (float(start) if start.strip() else 0.0,
                  float(end) if end.strip() else math.inf)
    except ValueError:
        window = (math.nan, math.nan)
    if not sep or not all(not math.isnan(v) for v in window) or not window[0] < window[1] \
            or window[0] < 0:
        raise ConfigError(f'--segment {text!r}: expected START:END in s from the bag start, '
                          '0 <= START < END')
    return window


def time_windows(start: Optional[float], end: Optional[float],
                 segments: Sequence[str]) -> list[tuple[float, float]]:
    """The windows of ``--start``/``--end`` and ``--segment`` options (all: the whole bag)."""
    windows = [parse_segment(s) for s in segments]
    if start is not None or end is not None:
        lo, hi = 0.0 if start is None else start, math.inf if end is None else end
        if not 0 <= lo < hi:
            raise ConfigError(f'--start {lo:g} / --end {hi:g}: expected 0 <= START < END (s '
                              'from the bag start)')
        windows.append((lo, hi))
    return windows


def check_windows(windows: Sequence[tuple[float, float]], span_ns: tuple[int, int],
                  bag: 'str | Path') -> None:
    """Raise ConfigError naming the bag and its time span for a window that starts past it."""
    duration = (span_ns[1] - span_ns[0]) / NS_PER_S
    for lo, hi in windows:
        if lo >= duration:
            raise ConfigError(f'{bag}: window {lo:g}:{hi:g} s is outside the bag, which spans '
                              f'0 to {duration:.3f} s from its start '
                              f'({span_ns[0] / NS_PER_S:.3f} to {span_ns[1] / NS_PER_S:.3f} s)')


def in_windows(stamps_s: np.ndarray, windows: Sequence[tuple[float, float]],
               span_ns: tuple[int, int]) -> np.ndarray:
    """Mask (N,) of the stamps (s) within any window (s from the bag's start; none given: all)."""
    if not windows:
        return np.ones(len(stamps_s), dtype=bool)
    since = (np.asarray(stamps_s) * NS_PER_S - span_ns[0]) / NS_PER_S
    keep = np.zeros(len(since), dtype=bool)
    for lo, hi in windows:
        keep |= (since >= lo) & (since <= hi)
    return keep


def select_segments(samples: SampleSet, windows: Sequence[tuple[float, float]],
                    span_ns: tuple[int, int], bag: 'str | Path') -> SampleSet:
    """The samples stamped within any window (s from the bag's start; none given: all).

    Raises ConfigError naming the bag and its time span for a window outside it or a selection
    without samples.
    """
    if not windows:
        return samples
    check_windows(windows, span_ns, bag)
    keep = in_windows(samples.stamps, windows, span_ns)
    if not keep.any():
        duration = (span_ns[1] - span_ns[0]) / NS_PER_S
        raise ConfigError(f'{bag}: no valid sample in the window(s) '
                          f'{", ".join(f"{lo:g}:{hi:g}" for lo, hi in windows)} s (the bag '
                          f'spans 0 to {duration:.3f} s from its start)')
    return samples.subset(keep)
