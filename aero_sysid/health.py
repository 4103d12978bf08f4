"""Run-time health of a node: fault counters, rate-limited warnings and diagnostic summaries.

Plain Python (no rclpy): the nodes count events here and publish :func:`summarise`'s statuses on
``/diagnostics``; the tests drive it with a fake clock.
"""

from dataclasses import dataclass, field
import time
from typing import Callable, Mapping, Optional

# Levels, numerically equal to diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR, STALE.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass(frozen=True)
class Status:
    """One diagnostic entry: ``values`` maps a key to a printable value."""

    name: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


class Health:
    """Counters keyed by a short reason, with at most one warning per reason per period.

    ``clock`` returns seconds (monotonic); ``warn_period_s`` is the shortest interval between two
    warnings for the same reason.
    """

    def __init__(self, warn_period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if warn_period_s < 0.0:
            raise ValueError(f'warn_period_s must be >= 0, got {warn_period_s!r}')
        self._period = warn_period_s
        self._clock = clock
        self._counts: dict[str, int] = {}
        self._last_warned: dict[str, float] = {}
        self._reported: dict[str, int] = {}

    def count(self, reason: str, detail: str = '', n: int = 1) -> Optional[str]:
        """Add ``n`` to ``reason``; return a warning text when one is due, else None."""
        total = self._counts.get(reason, 0) + n
        self._counts[reason] = total
        now = self._clock()
        last = self._last_warned.get(reason)
        if last is not None and now - last < self._period:
            return None
        self._last_warned[reason] = now
        text = f'{reason} ({total} so far)'
        return f'{text}: {detail}' if detail else text

    @property
    def counts(self) -> dict[str, int]:
        """Totals since start, by reason (a copy)."""
        return dict(self._counts)

    def new_since_last_report(self) -> dict[str, int]:
        """Counts added since the previous call, by reason (only reasons that grew)."""
        new = {k: v - self._reported.get(k, 0) for k, v in self._counts.items()
               if v > self._reported.get(k, 0)}
        self._reported = dict(self._counts)
        return new


class Rates:
    """Per-key rates (Hz) from cumulative counts, over the interval between two updates."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._since = clock()
        self._last: dict[str, int] = {}

    def update(self, totals: Mapping[str, int]) -> dict[str, float]:
        """Rate of each key of ``totals`` since the previous call; starts a new interval."""
        now = self._clock()
        span = now - self._since
        rates = {k: (v - self._last.get(k, 0)) / span if span > 0.0 else 0.0
                 for k, v in totals.items()}
        self._since, self._last = now, dict(totals)
        return rates


def summarise(name: str, *, counters: Mapping[str, int], new_faults: Mapping[str, int],
              rates: Mapping[str, float], input_age_s: Optional[float], stale_after_s: float,
              model_version: Optional[int] = None, needs_model: bool = False,
              extra: Optional[Mapping[str, str]] = None) -> list[Status]:
    """Diagnostic statuses for one node.

    ``counters`` are fault totals and ``new_faults`` those since the last summary; ``rates`` are
    message rates (Hz); ``input_age_s`` is the time since the last input (None: none yet).
    Returns an ``input`` status (STALE when no input arrived within ``stale_after_s``, WARN when
    faults were counted since the last summary, else OK) and, when ``needs_model``, a ``model``
    status (ERROR until a model is loaded).
    """
    values = {f'rate/{k} (Hz)': f'{v:.1f}' for k, v in sorted(rates.items())}
    values.update({f'faults/{k}': str(v) for k, v in sorted(counters.items())})
    if extra:
        values.update(extra)
    if input_age_s is None:
        level, message = STALE, 'no input yet'
    elif input_age_s > stale_after_s:
        level, message = STALE, f'no input for {input_age_s:.1f} s'
    elif new_faults:
        level = WARN
        message = 'faults: ' + ', '.join(f'{k} x{v}' for k, v in sorted(new_faults.items()))
    else:
        level, message = OK, 'ok'
    statuses = [Status(f'{name}: input', level, message, values)]
    if needs_model:
        if model_version is None:
            statuses.append(Status(f'{name}: model', ERROR, 'no model loaded'))
        else:
            statuses.append(Status(f'{name}: model', OK, f'version {model_version}',
                                   {'version': str(model_version)}))
    return statuses


# Rejection reasons about a message's stamp (see aero_sysid.messages.records), reported per topic.
STAMP_REASONS = ('zero_stamp', 'bad_stamp', 'out_of_order', 'duplicate', 'future', 'time_jump')


class StampMonitor:
    """Per-topic stamp health, reported like diagnostic_updater's ``TimeStampStatus``.

    ``observe(topic, delay_s)`` records an accepted message whose stamp is ``delay_s`` behind the
    receiving clock; ``reject(topic, reason, n)`` counts stamp rejections. :meth:`status`
    summarises the interval since its previous call: WARN naming each topic and reason that had
    rejections in the interval, else OK; values are the earliest and latest delay (s) per topic
    in the interval and the rejection totals since start.
    """

    def __init__(self) -> None:
        self._totals: dict[tuple[str, str], int] = {}
        self._new: dict[tuple[str, str], int] = {}
        self._delays: dict[str, tuple[float, float]] = {}

    def observe(self, topic: str, delay_s: float) -> None:
        """An accepted message on ``topic`` stamped ``delay_s`` before it was received."""
        lo, hi = self._delays.get(topic, (delay_s, delay_s))
        self._delays[topic] = (min(lo, delay_s), max(hi, delay_s))

    def reject(self, topic: str, reason: str, n: int = 1) -> None:
        """``n`` messages on ``topic`` refused for ``reason`` (one of STAMP_REASONS)."""
        key = (topic, reason)
        self._totals[key] = self._totals.get(key, 0) + n
        self._new[key] = self._new.get(key, 0) + n

    @property
    def totals(self) -> dict[tuple[str, str], int]:
        """Rejections since start, by (topic, reason) (a copy)."""
        return dict(self._totals)

    def status(self, name: str) -> Status:
        """The ``<name>: stamps`` status for the interval since the previous call."""
        values = {}
        for topic, (lo, hi) in sorted(self._delays.items()):
            values[f'{topic}/earliest delay (s)'] = f'{lo:.4f}'
            values[f'{topic}/latest delay (s)'] = f'{hi:.4f}'
        values.update({f'{topic}/{reason}': str(n)
                       for (topic, reason), n in sorted(self._totals.items())})
        if self._new:
            level = WARN
            message = 'rejected stamps: ' + ', '.join(
                f'{topic} {reason} x{n}' for (topic, reason), n in sorted(self._new.items()))
        else:
            level, message = OK, 'ok'
        self._new, self._delays = {}, {}
        return Status(f'{name}: stamps', level, message, values)


class SourceWatch:
    """Which input topics have gone silent: stale once their last message is ``timeout_s`` old.

    ``seen(topic)`` on every message; :meth:`update` returns the topics that went stale and those
    that resumed since its previous call (a topic is watched from its first message on).
    ``clock`` returns seconds (monotonic).
    """

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f'timeout_s must be > 0, got {timeout_s!r}')
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._last: dict[str, float] = {}
        self._stale: set[str] = set()

    def seen(self, topic: str) -> None:
        """A message arrived on ``topic`` now."""
        self._last[topic] = self._clock()

    def ages(self) -> dict[str, float]:
        """Seconds since the last message, per topic seen so far."""
        now = self._clock()
        return {topic: now - t for topic, t in self._last.items()}

    @property
    def stale(self) -> set[str]:
        """The topics stale at the latest :meth:`update` (a copy)."""
        return set(self._stale)

    def update(self) -> tuple[list[str], list[str]]:
        """(topics that went stale, topics that resumed) since the previous call, sorted."""
        now_stale = {t for t, age in self.ages().items() if age > self.timeout_s}
        went, back = sorted(now_stale - self._stale), sorted(self._stale - now_stale)
        self._stale = now_stale
        return went, back

    def status(self, name: str) -> Status:
        """The ``<name>: sources`` status: STALE naming the silent topics, else OK."""
        ages = self.ages()
        values = {f'{topic}/age (s)': f'{age:.3f}' for topic, age in sorted(ages.items())}
        values['stale_timeout (s)'] = f'{self.timeout_s:g}'
        stale = sorted(t for t, age in ages.items() if age > self.timeout_s)
        if stale:
            return Status(f'{name}: sources', STALE, 'stale: ' + ', '.join(
                f'{t} silent for {ages[t]:.1f} s' for t in stale), values)
        return Status(f'{name}: sources', OK, 'ok' if ages else 'no input yet', values)
