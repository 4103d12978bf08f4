"""Stamp alignment of multi-rate streams onto the IMU clock (never by arrival order).

Each IMU record is a sample; every other required stream is interpolated onto its stamp between
the stream's last record at or before it and its first record at or after it, each within
``max_gap``. ``'linear'`` uses those two records; ``'cubic'`` adds their outer neighbours when
they are within ``max_gap`` too (4-point Lagrange; 3 points or linear where one is missing).
Linear errs by up to Δ²/8·max|f''| for records Δ apart: 1e-4 rad of angle of attack from 50 Hz
odometry in a brisk manoeuvre. Cubic is exact for cubics but waits for one more record (one
period of the slower stream) before a sample is complete.

A sample waits while a stream has nothing at or after its stamp yet; once it has (streams are in
stamp order, see :class:`~aero_sysid.messages.records.StampGuard`), whether the sample can be
aligned is decided from stamps alone, so the output does not depend on how the streams' arrivals
interleave. A sample that can never be aligned is dropped as 'stale'; one that waits more than
``max_wait`` of data time (the newest stamp seen on any stream) for a silent stream is dropped as
'stale' too. Streams stamped identically align the moment the last one arrives.

Optional streams are required (``True``), ignored (``False``) or ``None``: required for samples
stamped at or after the stream's first record (so a live node can start before knowing whether
the topic exists; offline callers know and should say). With a ``start_grace``, samples in the
first ``start_grace`` of data time (after the start or a reset) wait for such a stream, and one
whose first record is stamped within that grace is required from the start: the first samples
are then aligned with it or dropped, never computed without it because its first record came a
moment after the IMU's. A stream first stamped later joins from its first record.
"""

from bisect import bisect_left, bisect_right
from collections import deque
from dataclasses import dataclass
from typing import Callable, Mapping, Optional, Sequence

import numpy as np

from aero_sysid.messages.records import NS_PER_S, Record

INTERPOLATIONS = ('linear', 'cubic')
MAX_BUFFER = 4096  # records held per stream; beyond this the oldest is dropped ('overflow')


@dataclass(frozen=True)
class AlignedState:
    """The IMU record at ``stamp_ns`` and every aligned stream's values interpolated onto it."""

    stamp_ns: int
    values: Mapping[str, np.ndarray]  # kind -> (n_fields,), 'imu' included


class _Stream:
    """One non-IMU stream's buffered records, in stamp order."""

    def __init__(self) -> None:
        self.stamps: deque[int] = deque()
        self.values: deque[np.ndarray] = deque()
        self.first: Optional[int] = None  # stamp of the first record since the last reset

    def append(self, record: Record) -> None:
        if self.first is None:
            self.first = record.stamp_ns
        self.stamps.append(record.stamp_ns)
        self.values.append(record.values)

    def prune(self, before: int, keep: int) -> None:
        """Drop records not needed by samples at or after ``before`` (``keep`` at or before it)."""
        while len(self.stamps) > keep and self.stamps[keep] <= before:
            self.stamps.popleft()
            self.values.popleft()

    def clear(self) -> None:
        self.stamps.clear()
        self.values.clear()
        self.first = None


class StampAligner:
    """Align ``required`` and ``optional`` streams onto IMU stamps (``interpolation`` above).

    ``add(record)`` returns the :class:`AlignedState` list that became ready, in stamp order.
    Dropped samples are reported to ``on_drop(reason, detail)`` with reasons 'stale',
    'overflow' or (from :meth:`flush`) 'end_of_data'. ``start_grace`` (s, or None: none) is
    described in the module docstring.
    """

    def __init__(self, required: Sequence[str], optional: Mapping[str, Optional[bool]],
                 max_gap: float, max_wait: float, on_drop: Callable[[str, str], None],
                 interpolation: str = 'linear', start_grace: Optional[float] = None) -> None:
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f'unknown interpolation {interpolation!r}')
        self.cubic = interpolation == 'cubic'
        self.max_gap_ns = int(round(max_gap * NS_PER_S))
        self.max_wait_ns = int(round(max_wait * NS_PER_S))
        self.start_grace_ns = (None if start_grace is None
                               else int(round(start_grace * NS_PER_S)))
        self._always = tuple(required) + tuple(k for k, use in optional.items() if use)
        self._auto = tuple(k for k, use in optional.items() if use is None)
        self._streams = {kind: _Stream() for kind in self._always + self._auto}
        self._pending: deque[Record] = deque()   # IMU records waiting for the other streams
        self._clock: Optional[int] = None        # newest stamp seen on any stream
        self._start: Optional[int] = None        # first stamp seen since the last reset
        self._ended = False                      # flush: no more records will come
        self._last_imu: Optional[int] = None
        # the first pending sample's stamp and the streams aligned onto it so far
        self._head: Optional[tuple[int, dict[str, np.ndarray]]] = None
        self._on_drop = on_drop

    def add(self, record: Record) -> list[AlignedState]:
        """Buffer one record (IMU or another aligned stream) and return what became ready."""
        if record.kind == 'imu':
            self._pending.append(record)
            self._last_imu = record.stamp_ns
            if len(self._pending) > MAX_BUFFER:
                self._drop(self._pending.popleft(), 'overflow', 'more IMU samples waiting than '
                           f'the {MAX_BUFFER}-sample buffer holds')
        elif record.kind in self._streams:
            stream = self._streams[record.kind]
            stream.append(record)
            if len(stream.stamps) > MAX_BUFFER:
                stream.stamps.popleft()
                stream.values.popleft()
                self._on_drop('overflow', f'{record.kind}: more records buffered than '
                              f'{MAX_BUFFER}; the IMU stream is lagging')
        else:
            return []
        if self._start is None:
            self._start = record.stamp_ns
        self._clock = record.stamp_ns if self._clock is None else max(self._clock,
                                                                         record.stamp_ns)
        return self._drain()

    def flush(self) -> list[AlignedState]:
        """End of data: return the samples held only by the start grace; drop the rest."""
        self._ended = True
        out = self._drain()
        while self._pending:
            self._drop(self._pending.popleft(), 'end_of_data',
                       'no record at or after this stamp before the data ended')
        return out

    def reset(self) -> None:
        """Forget every buffered record and sample."""
        for stream in self._streams.values():
            stream.clear()
        self._pending.clear()
        self._clock = None
        self._start = None
        self._ended = False
        self._last_imu = None
        self._head = None

    def _in_grace(self, stamp: int) -> bool:
        """Whether ``stamp`` lies within the start grace (so optional streams are awaited)."""
        return (self.start_grace_ns is not None and self._start is not None
                and stamp - self._start <= self.start_grace_ns)

    def _required(self, stamp: int) -> Sequence[str]:
        if not self._auto:
            return self._always
        auto = []
        for kind in self._auto:
            first = self._streams[kind].first
            if first is not None and (stamp >= first or self._in_grace(first)):
                auto.append(kind)
        return list(self._always) + auto

    def _awaiting_optional(self) -> bool:
        """Whether the start grace still runs with an optional stream not seen yet."""
        return (not self._ended and self._clock is not None and self._in_grace(self._clock)
                and any(self._streams[k].first is None for k in self._auto))

    def _drain(self) -> list[AlignedState]:
        out = []
        while self._pending:
            imu = self._pending[0]
            t = imu.stamp_ns
            if self._head is None or self._head[0] != t:
                self._head = (t, {'imu': imu.values})
            values = self._head[1]   # what is interpolated once stays so: kept while waiting
            waiting = []
            failed = None
            for kind in self._required(t):
                if kind in values:
                    continue
                result = self._interpolate(kind, t)
                if result is None:
                    waiting.append(kind)
                elif isinstance(result, str):
                    failed = result
                    break
                else:
                    values[kind] = result
            if failed is not None:
                self._drop(self._pending.popleft(), 'stale', failed)
            elif not waiting and self._awaiting_optional():
                break
            elif not waiting:
                out.append(AlignedState(t, values))
                self._pending.popleft()
            elif self._clock is not None and self._clock - t > self.max_wait_ns:
                self._drop(self._pending.popleft(), 'stale',
                           f'{", ".join(waiting)}: nothing at or after the stamp within '
                           f'{self.max_wait_ns / NS_PER_S:g} s of data time')
            else:
                break
        horizon = self._pending[0].stamp_ns if self._pending else self._last_imu
        if horizon is not None:
            for stream in self._streams.values():
                stream.prune(horizon, keep=2 if self.cubic else 1)
        return out

    def _interpolate(self, kind: str, t: int) -> 'np.ndarray | str | None':
        """Values of ``kind`` at ``t``; None: wait; str: can never be aligned (why)."""
        stream = self._streams[kind]
        stamps = stream.stamps
        after = bisect_left(stamps, t)
        if after == len(stamps):
            return None
        before = bisect_right(stamps, t) - 1
        if before < 0:
            return f'{kind}: no record at or before the stamp'
        t0, t1 = stamps[before], stamps[after]
        if t - t0 > self.max_gap_ns or t1 - t > self.max_gap_ns:
            return (f'{kind}: records {(t - t0) / NS_PER_S:.3f} s before and '
                    f'{(t1 - t) / NS_PER_S:.3f} s after the stamp (max_gap '
                    f'{self.max_gap_ns / NS_PER_S:g} s)')
        if t1 == t0:
            return stream.values[before]
        index = [before, after]
        if self.cubic:
            if after + 1 == len(stamps):
                return None
            if stamps[after + 1] - t1 <= self.max_gap_ns:
                index.append(after + 1)
            if before > 0 and t0 - stamps[before - 1] <= self.max_gap_ns:
                index.insert(0, before - 1)
        return _lagrange([stamps[i] for i in index], [stream.values[i] for i in index], t)

    def _drop(self, imu: Record, reason: str, detail: str) -> None:
        self._on_drop(reason, f'sample at {imu.stamp_ns / NS_PER_S:.6f} s: {detail}')


def _lagrange(stamps: Sequence[int], values: Sequence[np.ndarray], t: int) -> np.ndarray:
    """The polynomial through ``(stamps[j], values[j])`` (2 to 4 points) evaluated at ``t``."""
    weights = []
    for j, tj in enumerate(stamps):
        weight = 1.0
        for m, tm in enumerate(stamps):
            if m != j:
                weight *= (t - tm) / (tj - tm)  # differences of integer ns: no cancellation
        weights.append(weight)
    out = weights[0] * values[0]
    for weight, value in zip(weights[1:], values[1:]):
        out = out + weight * value
    return out
