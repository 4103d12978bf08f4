"""A bounded sample store for on-line training that keeps the whole flight envelope covered.

A first-in-first-out buffer forgets the take-off and the one high-alpha pass as soon as the
aircraft cruises for a while, and the network retrained on it forgets them too. The
``CoverageBuffer`` instead bins samples on a coarse grid over the inputs (cells ``cell_fraction``
standard deviations wide, fixed when the buffer first fills) and, when full, thins only the most
crowded cells: every cell keeps its newest samples up to a common cap, so sparsely visited parts
of the envelope are never evicted while densely flown ones stay recent.
"""

from typing import Optional

import numpy as np


class CoverageBuffer:
    """At most ``capacity`` samples of (stamp, inputs (n_in,), outputs (n_out,), weight).

    When full it is thinned to ``(1 - slack) · capacity`` at once, so the O(capacity) thinning
    runs once per ``slack · capacity`` new samples, not on every one.
    """

    def __init__(self, capacity: int, n_inputs: int, n_outputs: int, *,
                 cell_fraction: float = 0.5, slack: float = 0.05) -> None:
        if capacity < 10:
            raise ValueError(f'buffer capacity must be >= 10, got {capacity}')
        if cell_fraction <= 0 or not 0 < slack < 0.5:
            raise ValueError('cell_fraction must be > 0 and slack in (0, 0.5)')
        self.capacity = int(capacity)
        self.cell_fraction = float(cell_fraction)
        self.slack = float(slack)
        self._stamps = np.empty(capacity)
        self._inputs = np.empty((capacity, n_inputs))
        self._outputs = np.empty((capacity, n_outputs))
        self._weights = np.empty(capacity)
        self._seq = np.empty(capacity, dtype=np.int64)   # arrival order
        self._n = 0
        self._next_seq = 0
        self.cell_width: Optional[np.ndarray] = None     # (n_in,), set when first full

    def __len__(self) -> int:
        return self._n

    def add(self, stamps: np.ndarray, inputs: np.ndarray, outputs: np.ndarray,
            weights: Optional[np.ndarray] = None) -> None:
        """Append samples (m,), (m, n_in), (m, n_out), (m,) or None (weight 1)."""
        m = len(stamps)
        w = np.ones(m) if weights is None else np.asarray(weights, dtype=float)
        start = 0
        while start < m:
            if self._n == self.capacity:
                self._thin()
            take = min(m - start, self.capacity - self._n)
            dst = slice(self._n, self._n + take)
            src = slice(start, start + take)
            self._stamps[dst] = stamps[src]
            self._inputs[dst] = inputs[src]
            self._outputs[dst] = outputs[src]
            self._weights[dst] = w[src]
            self._seq[dst] = np.arange(self._next_seq, self._next_seq + take)
            self._next_seq += take
            self._n += take
            start += take

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (stamps, inputs, outputs, weights, arrival numbers), in arrival order.

        The arrival number of a sample (0 for the first ever added) never changes.
        """
        order = np.argsort(self._seq[:self._n], kind='stable')
        return (self._stamps[order], self._inputs[order], self._outputs[order],
                self._weights[order], self._seq[order])

    def _cell_ids(self, x: np.ndarray, width: np.ndarray) -> np.ndarray:
        keys = np.floor(x / width).astype(np.int64)
        return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)

    def _thin(self) -> None:
        n, target = self._n, int(self.capacity * (1.0 - self.slack))
        if self.cell_width is None:
            std = self._inputs[:n].std(axis=0)
            self.cell_width = self.cell_fraction * np.where(std > 0, std, 1.0)
        cell = self._cell_ids(self._inputs[:n], self.cell_width)
        counts = np.bincount(cell)
        # Largest common cap c with Σ min(count, c) <= target.
        lo, hi = 0, int(counts.max())
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if np.minimum(counts, mid).sum() <= target:
                lo = mid
            else:
                hi = mid - 1
        cap = lo
        # Rank of each sample within its cell, newest first.
        order = np.lexsort((-self._seq[:n], cell))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n) - np.repeat(starts, counts)
        keep = rank < cap
        # Fill up to the target with the newest of the next-ranked samples.
        spare = target - int(keep.sum())
        if spare > 0:
            extra = np.flatnonzero(rank == cap)
            extra = extra[np.argsort(-self._seq[extra])][:spare]
            keep[extra] = True
        idx = np.flatnonzero(keep)
        k = len(idx)
        for a in (self._stamps, self._inputs, self._outputs, self._weights, self._seq):
            a[:k] = a[idx]
        self._n = k
