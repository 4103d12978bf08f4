"""Wall-clock timing of a callable: warm-up, repeated blocks, median per call."""

from dataclasses import dataclass
import statistics
import time
from typing import Callable


@dataclass(frozen=True)
class Timing:
    """Seconds per call over ``blocks`` timed blocks of ``calls_per_block`` calls each."""

    median_s: float
    best_s: float
    blocks: int
    calls_per_block: int

    @property
    def median_us(self) -> float:
        """Median microseconds per call."""
        return self.median_s * 1e6


def time_call(fn: Callable[[], object], *, blocks: int = 15, block_s: float = 0.02,
              warmup_s: float = 0.05) -> Timing:
    """Time ``fn()``: warm up for ``warmup_s``, then ``blocks`` blocks of about ``block_s`` each.

    The number of calls per block is chosen from the warm-up so that one block lasts about
    ``block_s`` (at least one call), which keeps timer resolution and loop overhead negligible.
    Returns the median and the best per-call time over the blocks.
    """
    if blocks < 1:
        raise ValueError('blocks must be >= 1')
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= warmup_s:
            break
    per_call = elapsed / calls
    n = max(1, int(block_s / per_call))
    samples = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return Timing(statistics.median(samples), min(samples), blocks, n)


def time_once(fn: Callable[[], object]) -> float:
    """Seconds one call of ``fn()`` takes (for work that is long enough to time once)."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
