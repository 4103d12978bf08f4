"""The flight envelope a model was trained on: input ranges and where in them data existed.

A network's derivatives are only trustworthy where it saw data. ``Envelope`` keeps, per model
input, the training range widened by a small margin, and for every pair of inputs a coarse
occupancy grid (``bins`` × ``bins`` cells over the two ranges, dilated by ``dilation`` cells), so
a sample with each input inside its range but in a combination never flown (high alpha at high
airspeed, say) is flagged too. Pairwise grids stay small in any dimension, unlike a full grid
over all inputs, which is almost empty beyond three or four inputs.
"""

from dataclasses import dataclass, field
import itertools
from typing import Any, Mapping, Sequence, Union

import numpy as np


@dataclass(frozen=True, eq=False)
class Envelope:
    """Input ranges (``lower``, ``upper``: (n,) in the inputs' units) and pairwise occupancy.

    ``pairs``: index pairs (i, j), i < j (one pair (0, 0) for a single input: a 1-D grid);
    ``occupied``: (P, bins, bins) bool, True where a training sample fell (after dilation).
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    bins: int
    pairs: tuple[tuple[int, int], ...]
    occupied: np.ndarray
    _pair_i: np.ndarray = field(init=False, repr=False)
    _pair_j: np.ndarray = field(init=False, repr=False)
    _pair_offset: np.ndarray = field(init=False, repr=False)
    _occupied_flat: np.ndarray = field(init=False, repr=False)
    _ranges: tuple[tuple[float, float, float], ...] = field(init=False, repr=False)
    _pair_lookup: tuple[tuple[int, int, int], ...] = field(init=False, repr=False)
    _occupied_bytes: bytes = field(init=False, repr=False)

    @classmethod
    def from_inputs(cls, x: np.ndarray, names: Sequence[str], *, margin: float = 0.05,
                    bins: int = 10, dilation: int = 1) -> 'Envelope':
        """The envelope of training inputs x (N, n) named ``names``.

        ``margin``: fraction of each input's span added on both sides; ``bins``: cells per input
        in the pairwise grids; ``dilation``: occupied cells are grown by this many cells.
        """
        x = np.asarray(x, dtype=float)
        names = tuple(names)
        if x.ndim != 2 or x.shape[1] != len(names) or x.shape[0] == 0:
            raise ValueError(f'inputs must be (N>0, {len(names)}), got {x.shape}')
        x = x[np.all(np.isfinite(x), axis=1)]
        if x.shape[0] == 0:
            raise ValueError('no finite input rows')
        if bins < 1 or dilation < 0 or margin < 0:
            raise ValueError('bins >= 1, dilation >= 0 and margin >= 0 required')
        lo, hi = x.min(axis=0), x.max(axis=0)
        span = np.maximum(hi - lo, 1e-6 * np.maximum(1.0, np.maximum(abs(lo), abs(hi))))
        lower, upper = lo - margin * span, hi + margin * span
        n = len(names)
        pairs = tuple(itertools.combinations(range(n), 2)) if n > 1 else ((0, 0),)
        cells = _cells(x, lower, upper, bins)
        occupied = np.zeros((len(pairs), bins, bins), dtype=bool)
        for p, (i, j) in enumerate(pairs):
            grid = np.zeros((bins, bins), dtype=bool)
            grid[cells[:, i], cells[:, j]] = True
            occupied[p] = _dilate(grid, dilation)
        return cls(names, lower, upper, int(bins), pairs, occupied)

    def __post_init__(self) -> None:
        """Lookup tables for :meth:`contains`: one flat index per (pair, cell)."""
        i, j = (np.array([p[k] for p in self.pairs], dtype=np.int64) for k in (0, 1))
        object.__setattr__(self, '_pair_i', i)
        object.__setattr__(self, '_pair_j', j)
        object.__setattr__(self, '_pair_offset',
                           np.arange(len(self.pairs), dtype=np.int64) * self.bins ** 2)
        object.__setattr__(self, '_occupied_flat', self.occupied.reshape(-1))
        # The same tables as plain Python numbers, for one sample (see _contains_one).
        object.__setattr__(self, '_ranges', tuple(
            (float(lo), float(hi), float(hi - lo)) for lo, hi in zip(self.lower, self.upper)))
        object.__setattr__(self, '_pair_lookup', tuple(
            (p * self.bins ** 2, i, j) for p, (i, j) in enumerate(self.pairs)))
        object.__setattr__(self, '_occupied_bytes', self._occupied_flat.tobytes())

    def contains(self, x: np.ndarray) -> Union[np.ndarray, bool]:
        """True per sample (x (N, n) -> (N,) bool; x (n,) -> bool) inside the envelope."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != len(self.names):
            raise ValueError(f'expected {len(self.names)} inputs, got {x.shape[-1]}')
        if x.ndim == 1:
            return self._contains_one(x.tolist())
        inside = np.all((x >= self.lower) & (x <= self.upper), axis=1)    # False for NaN
        cells = _cells(np.where(np.isfinite(x), x, self.lower), self.lower, self.upper,
                       self.bins)                                      # (N, n)
        flat = self._pair_offset + cells[:, self._pair_i] * self.bins + cells[:, self._pair_j]
        inside &= self._occupied_flat[flat].all(axis=1)
        return inside

    def _contains_one(self, values: list[float]) -> bool:
        """:meth:`contains` for one sample in plain Python floats (no numpy call per step).

        The same float64 operations as :func:`_cells` (IEEE arithmetic, truncation to int),
        so the decision is identical; it stops at the first input out of range (or NaN).
        """
        bins, cells = self.bins, []
        for v, (lo, hi, span) in zip(values, self._ranges):
            if not lo <= v <= hi:
                return False
            cells.append(min(int((v - lo) / span * bins), bins - 1))
        table = self._occupied_bytes
        for offset, i, j in self._pair_lookup:
            if not table[offset + cells[i] * bins + cells[j]]:
                return False
        return True

    def outside(self, x: np.ndarray) -> tuple[str, ...]:
        """For one sample x (n,): the inputs out of range and the input pairs never seen."""
        x = np.asarray(x, dtype=float).reshape(-1)
        out = [n for n, v, lo, hi in zip(self.names, x, self.lower, self.upper)
               if not lo <= v <= hi]
        cells = _cells(np.where(np.isfinite(x), x, self.lower).reshape(1, -1), self.lower,
                       self.upper, self.bins)[0]
        for p, (i, j) in enumerate(self.pairs):
            if not self.occupied[p, cells[i], cells[j]]:
                out.append(self.names[i] if i == j else f'{self.names[i]}×{self.names[j]}')
        return tuple(out)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form: ranges as lists, each pair's occupied cells as flat indices."""
        return {'names': list(self.names), 'lower': self.lower.tolist(),
                'upper': self.upper.tolist(), 'bins': self.bins,
                'pairs': [list(p) for p in self.pairs],
                'occupied': [np.flatnonzero(g).tolist() for g in self.occupied]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'Envelope':
        """Inverse of :meth:`to_dict`; raises ValueError on a malformed dict."""
        try:
            names = tuple(str(n) for n in d['names'])
            lower = np.asarray(d['lower'], dtype=float)
            upper = np.asarray(d['upper'], dtype=float)
            bins = int(d['bins'])
            pairs = tuple((int(i), int(j)) for i, j in d['pairs'])
            occupied = np.zeros((len(pairs), bins, bins), dtype=bool)
            for p, cells in enumerate(d['occupied']):
                occupied[p].flat[np.asarray(cells, dtype=np.int64)] = True
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f'malformed envelope: {exc}') from exc
        n = len(names)
        if (lower.shape != (n,) or upper.shape != (n,) or len(d['occupied']) != len(pairs)
                or not np.all(np.isfinite(lower) & np.isfinite(upper) & (upper > lower))
                or any(not (0 <= i < n and 0 <= j < n) for i, j in pairs)):
            raise ValueError('malformed envelope: inconsistent names, ranges or pairs')
        return cls(names, lower, upper, bins, pairs, occupied)


def _cells(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, bins: int) -> np.ndarray:
    """Grid cell (0..bins-1) of every value of x (N, n) in its input's range [lower, upper]."""
    frac = (x - lower) / (upper - lower)
    return np.clip((frac * bins).astype(np.int64), 0, bins - 1)


def _dilate(grid: np.ndarray, cells: int) -> np.ndarray:
    """Grow the True cells of a 2-D bool grid by ``cells`` in every direction (square)."""
    out = grid.copy()
    for _ in range(cells):
        g = out.copy()
        g[1:, :] |= out[:-1, :]
        g[:-1, :] |= out[1:, :]
        out = g.copy()
        g[:, 1:] |= out[:, :-1]
        g[:, :-1] |= out[:, 1:]
        out = g
    return out
