"""Measured stamps and rates of a bag's topics (what a recorder really delivered).

A real recorder's rate is known only from its data: 10 Hz to 1 kHz, with stamp jitter. The
sampler's settings given in seconds or periods (``window_s``, ``gap_periods``) are resolved from
the median periods :func:`stream_periods` measures; :mod:`aero_sysid.sampling.quality` reports
the same stamps' rates, jitter and gaps.
"""

import itertools
from pathlib import Path
from typing import Mapping

import numpy as np

from aero_sysid.messages.bagio import read_messages
from aero_sysid.messages.records import HELD_KINDS, NS_PER_S, parse_serialised_many, Record

CHUNK = 8192   # messages decoded at a time


def topic_stamps(path: 'str | Path', kind_of: Mapping[str, str]
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Topic → (header stamps, log times) (int64 ns) of the valid messages of each topic.

    ``kind_of``: bag topic → kind. A kind without a header (mass) has its log times as stamps;
    a message the sampler would reject for its content is left out of the stamps only.
    """
    stamps: dict[str, list[int]] = {t: [] for t in kind_of}
    logs: dict[str, list[int]] = {t: [] for t in kind_of}
    messages = read_messages(path, topics=list(kind_of), serialised=True)
    while chunk := list(itertools.islice(messages, CHUNK)):
        by_topic: dict[str, list[tuple[int, bytes]]] = {}
        for topic, log_time, data in chunk:
            by_topic.setdefault(topic, []).append((log_time, data))
        for topic, rows in by_topic.items():
            logs[topic] += [t for t, _ in rows]
            if kind_of[topic] == 'mass':
                stamps[topic] += [t for t, _ in rows]
                continue
            records = parse_serialised_many(kind_of[topic], [d for _, d in rows])
            stamps[topic] += [r.stamp_ns for r in records if isinstance(r, Record)]
    return {t: (np.array(stamps[t], dtype=np.int64), np.array(logs[t], dtype=np.int64))
            for t in kind_of}


def median_period(stamps_ns: np.ndarray) -> float:
    """Median spacing (s) of increasing stamps (ns); NaN with fewer than two distinct ones."""
    steps = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    steps = steps[steps > 0]
    return float(np.median(steps)) / NS_PER_S if steps.size else float('nan')


def stream_periods(path: 'str | Path', kind_of: Mapping[str, str]) -> dict[str, float]:
    """Kind → median period (s) of each aligned (not held) stream in ``kind_of``."""
    aligned = {t: k for t, k in kind_of.items() if k not in HELD_KINDS}
    return {aligned[t]: median_period(s) for t, (s, _) in topic_stamps(path, aligned).items()}
