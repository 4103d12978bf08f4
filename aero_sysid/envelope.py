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
        env = cls(names, lower, upper, int(bins), pairs,
                  np.zeros((len(pairs), bins, bins), dtype=bool))
        cells = env._cells(x)
        for p, (i, j) in enumerate(pairs):
            grid = np.zeros((bins, bins), dtype=bool)
            grid[cells[:, i], cells[:, j]] = True
            env.occupied[p] = _dilate(grid, dilation)
        return env

    def __post_init__(self) -> None:
        """Lookup tables for :meth:`contains`: one flat index per (pair, cell)."""
        i, j = (np.array([p[k] for p in self.pairs], dtype=np.int64) for k in (0, 1))
        object.__setattr__(self, '_pair_i', i)
        object.__setattr__(self, '_pair_j', j)
        object.__setattr__(self, '_pair_offset',
                           np.arange(len(self.pairs), dtype=np.int64) * self.bins ** 2)
        object.__setattr__(self, '_occupied_flat', self.occupied.reshape(-1))

    def _cells(self, x: np.ndarray) -> np.ndarray:
        frac = (x - self.lower) / (self.upper - self.lower)
        return np.clip((frac * self.bins).astype(np.int64), 0, self.bins - 1)

    def contains(self, x: np.ndarray) -> Union[np.ndarray, bool]:
        """True per sample (x (N, n) -> (N,) bool; x (n,) -> bool) inside the envelope."""
        x = np.asarray(x, dtype=float)
        one = x.ndim == 1
        xs = x.reshape(1, -1) if one else x
        if xs.shape[1] != len(self.names):
            raise ValueError(f'expected {len(self.names)} inputs, got {xs.shape[1]}')
        inside = np.all((xs >= self.lower) & (xs <= self.upper), axis=1)  # False for NaN
        cells = self._cells(np.where(np.isfinite(xs), xs, self.lower))     # (N, n)
        flat = self._pair_offset + cells[:, self._pair_i] * self.bins + cells[:, self._pair_j]
        inside &= self._occupied_flat[flat].all(axis=1)
        return bool(inside[0]) if one else inside

    def outside(self, x: np.ndarray) -> tuple[str, ...]:
        """For one sample x (n,): the inputs out of range and the input pairs never seen."""
        x = np.asarray(x, dtype=float).reshape(-1)
        out = [n for n, v, lo, hi in zip(self.names, x, self.lower, self.upper)
               if not lo <= v <= hi]
        cells = self._cells(np.where(np.isfinite(x), x, self.lower).reshape(1, -1))[0]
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
