"""Figure 7: replay and training time against the length of the flight, and their exponents.

Long flights are made by looping a shipped flight rather than simulating: :func:`loop_bag` copies
the state messages of a bag again and again, each copy shifted by the flight's length (the
stamps inside the serialised messages are patched too, so the sampler sees one continuous
flight); :func:`tile_samples` does the same for a sample set. Replay is timed end to end on the
looped bag; training is ``fit_model`` for a fixed number of epochs (so the work per epoch, which
is what grows with the data, is what is compared). The exponent is the slope of the log-log
least-squares line through (samples processed, seconds): 1 is linear.

A point is skipped, and said so, when the time the previous points project for it exceeds what
is left of the time budget; the exponent then comes from the points measured.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
import shutil
import struct
import time
from typing import Callable, Optional, Sequence

import numpy as np
from rosbags.rosbag2 import Writer

from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.messages.bagio import open_bag, TYPESTORE
from aero_sysid.messages.records import KINDS, NS_PER_S
from aero_sysid.sampling.samples import SampleSet

CDR_LITTLE_ENDIAN = (0, 1)   # encapsulation bytes 0-1 of a little-endian CDR message
STAMP_OFFSET = 4             # header.stamp (int32 sec, uint32 nanosec) follows the encapsulation
STAMP = struct.Struct('<iI')


def loop_bag(source: Path, out: Path, minutes: float) -> float:
    """Write ``out``: the state topics of ``source`` looped to ``minutes`` of flight; seconds.

    Every state message starts with a ``std_msgs/Header``, so its stamp sits at a fixed offset in
    the little-endian CDR bytes and is rewritten there; log times are shifted alike. Returns the
    looped flight's length in seconds.
    """
    with open_bag(source) as reader:
        conns = [c for c in reader.connections if c.topic.lstrip('/') in KINDS]
        raw = [(c.id, t, bytes(data)) for c, t, data in reader.messages(connections=conns)]
        topics = {c.id: (c.topic, c.msgtype) for c in conns}
    if not raw:
        raise ValueError(f'{source}: no state messages to loop')
    start, end = raw[0][1], raw[-1][1]
    step = min(b[1] - a[1] for a, b in zip(raw, raw[1:]) if b[1] > a[1])
    period = end - start + step
    loops = max(1, math.ceil(minutes * 60 * NS_PER_S / period))
    writer = Writer(out, version=9)
    writer.open()
    try:
        handles = {cid: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                   for cid, (topic, msgtype) in topics.items()}
        for k in range(loops):
            shift = k * period
            for cid, t, data in raw:
                if k:
                    patched = bytearray(data)
                    if tuple(patched[:2]) != CDR_LITTLE_ENDIAN:
                        raise ValueError(f'{source}: {topics[cid][0]} is not little-endian CDR')
                    sec, nanosec = STAMP.unpack_from(patched, STAMP_OFFSET)
                    stamp = sec * NS_PER_S + nanosec + shift
                    STAMP.pack_into(patched, STAMP_OFFSET, *divmod(stamp, NS_PER_S))
                    data = bytes(patched)
                writer.write(handles[cid], t + shift, data)
    finally:
        writer.close()
    return loops * period / NS_PER_S


def tile_samples(samples: SampleSet, minutes: float) -> SampleSet:
    """``samples`` repeated (stamps shifted by the span each time) to cover ``minutes``."""
    span = float(samples.stamps[-1] - samples.stamps[0]) + float(np.median(np.diff(
        samples.stamps)))
    copies = max(1, math.ceil(minutes * 60 / span))
    return SampleSet.concatenate([replace(samples, stamps=samples.stamps + k * span)
                                  for k in range(copies)])


def exponent(sizes: Sequence[float], seconds: Sequence[float]) -> float:
    """Slope of the least-squares line through (log size, log seconds); NaN for < 2 sizes."""
    if len(set(sizes)) < 2:
        return math.nan
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


@dataclass(frozen=True)
class Point:
    """One measured length: flight minutes (as looped or tiled), wall seconds, samples."""

    minutes: float
    seconds: float
    samples: int


@dataclass(frozen=True)
class Curve:
    """Measured points, the lengths skipped (minutes, reason) and the exponent."""

    points: tuple[Point, ...]
    skipped: tuple[tuple[float, str], ...]

    @property
    def exponent(self) -> float:
        """Log-log slope of seconds against samples processed."""
        return exponent([p.samples for p in self.points], [p.seconds for p in self.points])


def measure_curve(lengths: Sequence[float], run: Callable[[float], Point],
                  budget_s: float) -> Curve:
    """Run ``run(minutes)`` for each nominal length (ascending), within ``budget_s``.

    A length is skipped when the last point's seconds per minute, times the length, exceeds
    the budget left.
    """
    start = time.perf_counter()
    points: list[Point] = []
    skipped: list[tuple[float, str]] = []
    for length in sorted(lengths):
        left = budget_s - (time.perf_counter() - start)
        last: Optional[Point] = points[-1] if points else None
        projected = last.seconds / last.minutes * length if last is not None else 0.0
        if projected > left:
            skipped.append((length, f'projected {projected:.0f} s > {max(left, 0):.0f} s of '
                                    'budget left'))
            continue
        points.append(run(length))
    return Curve(tuple(points), tuple(skipped))


def replay_curve(source: Path, vehicle_file: Path, model_file: Path, work: Path,
                 lengths: Sequence[float], budget_s: float) -> Curve:
    """Replay time of ``source`` looped to each length (minutes)."""
    from aero_sysid.benchmarks.replay import run_replay

    def run(minutes: float) -> Point:
        bag = work / f'looped_{minutes:g}min'
        _remove(bag)
        flight_s = loop_bag(source, bag, minutes)
        t0 = time.perf_counter()
        n = run_replay(bag, vehicle_file, model_file, work / 'looped_replayed')
        elapsed = time.perf_counter() - t0
        _remove(work / 'looped_replayed')
        _remove(bag)
        return Point(flight_s / 60.0, elapsed, n)

    work.mkdir(parents=True, exist_ok=True)
    return measure_curve(lengths, run, budget_s)


def training_curve(samples: SampleSet, config: TrainingConfig, lengths: Sequence[float],
                   budget_s: float, epochs: int) -> Curve:
    """``fit_model`` time for ``epochs`` epochs (no early stop) on samples tiled to each length."""
    fixed = replace(config, max_epochs=epochs, patience=None)

    def run(minutes: float) -> Point:
        tiled = tile_samples(samples, minutes)
        t0 = time.perf_counter()
        fit_model(tiled, fixed)
        span = float(tiled.stamps[-1] - tiled.stamps[0])
        return Point(span / 60.0, time.perf_counter() - t0, len(tiled))

    return measure_curve(lengths, run, budget_s)


def _remove(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


def plot(curves: dict[str, Curve], path: Path) -> Path:
    """Log-log plot of every curve with a linear reference through its first point."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for name, curve in curves.items():
        if not curve.points:
            continue
        minutes = [p.minutes for p in curve.points]
        line, = ax.loglog(minutes, [p.seconds for p in curve.points], 'o-',
                          label=f'{name} (exponent {curve.exponent:.2f})')
        m0, s0 = minutes[0], curve.points[0].seconds
        ref = np.array([m0, max(max(minutes), m0 * 10)])
        ax.loglog(ref, s0 * ref / m0, ':', color=line.get_color(), alpha=0.6)
    ax.set_xlabel('flight length (min)')
    ax.set_ylabel('wall time (s)')
    ax.set_title('Scaling with data length (dotted: linear)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
