"""Figure 3: offline replay end to end against the bare rosbags read of the same bag.

``aero-sysid replay`` (read + deserialise + align + sample + estimate + write) runs in this
process exactly as the command does; the ceiling is rosbags reading and deserialising the same
state topics of the same bag with nothing else done, which no replay can beat. Both are timed
in the same run; medians over ``repeats``.
"""

from dataclasses import dataclass
from pathlib import Path
import shutil
import statistics
import time

from aero_sysid.estimation.replay import replay_bag
from aero_sysid.messages.bagio import bag_topics, open_bag, read_messages
from aero_sysid.messages.records import KINDS


@dataclass(frozen=True)
class ReplayResult:
    """Replay and ceiling timings of one bag (seconds, samples/s; flight time in s)."""

    samples: int
    seconds: float
    flight_s: float
    ceiling_messages: int
    ceiling_seconds: float

    @property
    def samples_per_s(self) -> float:
        """State samples estimated per second of replay."""
        return self.samples / self.seconds

    @property
    def realtime_factor(self) -> float:
        """Seconds of flight replayed per second of wall time."""
        return self.flight_s / self.seconds

    @property
    def ceiling_samples_per_s(self) -> float:
        """The samples/s replay would reach if reading the bag were all it did."""
        return self.samples / self.ceiling_seconds

    @property
    def ceiling_fraction(self) -> float:
        """Replay speed as a fraction of the ceiling."""
        return self.ceiling_seconds / self.seconds


def state_topics(bag: Path) -> list[str]:
    """The bag's topics that the replay reads: those named like a state kind."""
    return [t for t in bag_topics(bag) if t.lstrip('/') in KINDS]


def flight_seconds(bag: Path) -> float:
    """Seconds from the bag's first to its last message (log time = stamp in sim bags)."""
    with open_bag(bag) as reader:
        return (reader.end_time - reader.start_time) * 1e-9


def read_only(bag: Path, topics: list[str]) -> int:
    """Read and deserialise every message on ``topics``; return the count."""
    return sum(1 for _ in read_messages(bag, topics=topics))


def run_replay(bag: Path, vehicle_file: Path, model_file: Path, out: Path) -> int:
    """Replay ``bag`` into ``out`` as ``aero-sysid replay`` does; return the estimates written."""
    replay_bag(bag, vehicle_file, model_file, out, overwrite=True)
    with open_bag(out) as reader:
        return sum(c.msgcount for c in reader.connections if c.topic == 'derivatives')


def measure(bag: Path, vehicle_file: Path, model_file: Path, work: Path, *,
            repeats: int = 3) -> ReplayResult:
    """Median replay and ceiling times of ``bag`` over ``repeats`` alternating runs each."""
    topics = state_topics(bag)
    out = work / f'{bag.name}_replayed'
    replay_s, ceiling_s = [], []
    samples = messages = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        messages = read_only(bag, topics)
        ceiling_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        samples = run_replay(bag, vehicle_file, model_file, out)
        replay_s.append(time.perf_counter() - t0)
    shutil.rmtree(out, ignore_errors=True)
    return ReplayResult(samples, statistics.median(replay_s), flight_seconds(bag), messages,
                        statistics.median(ceiling_s))
