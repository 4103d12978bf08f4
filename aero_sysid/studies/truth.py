"""The simulator's answer key: the ``truth/*`` topics of a simulated bag as arrays."""

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from aero_sysid.errors import BagError, InvalidMessage
from aero_sysid.messages.arrays import decode
from aero_sysid.messages.bagio import read_messages
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.samples import GUST_INPUTS

TRUTH_TOPICS = ('truth/coefficients', 'truth/derivatives', 'truth/inputs')


@dataclass(frozen=True)
class TruthSeries:
    """One truth topic of a simulator bag as arrays.

    ``stamps`` (N,) s (log time = the IMU stamp the truth belongs to); ``values`` (N, rows) or
    (N, rows, cols) with the array's labels ``rows`` and ``cols``.
    """

    stamps: np.ndarray
    values: np.ndarray
    rows: tuple[str, ...]
    cols: Optional[tuple[str, ...]] = None

    def get(self, row: str, col: Optional[str] = None) -> np.ndarray:
        """The (N,) series of one element, e.g. ``get('CL')`` or ``get('Cm', 'alpha')``."""
        i = self.rows.index(row)
        if col is None:
            return self.values[:, i]
        if self.cols is None:
            raise KeyError(f'{row}: a 1-D truth array has no columns')
        return self.values[:, i, self.cols.index(col)]

    def index_at(self, stamps: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
        """Index (M,) of the truth row stamped within ``tolerance`` s of each stamp; -1: none."""
        stamps = np.asarray(stamps, dtype=float)
        n = len(self.stamps)
        if n == 0:
            return np.full(stamps.shape, -1)
        after = np.clip(np.searchsorted(self.stamps, stamps), 0, n - 1)
        before = np.clip(after - 1, 0, n - 1)
        nearest = np.where(np.abs(self.stamps[before] - stamps)
                           <= np.abs(self.stamps[after] - stamps), before, after)
        return np.where(np.abs(self.stamps[nearest] - stamps) <= tolerance, nearest, -1)

    def inputs_at(self, names: Sequence[str], index: np.ndarray) -> np.ndarray:
        """The true model inputs ``names`` at rows ``index`` of ``truth/inputs``: (M, len(names)).

        The truth's rates are the body rates relative to the air (JSBSim's aero rates; the
        package's simulator has no rotational gusts, so its body rates are those), so the
        rotational-gust inputs (which turn the gyro's rates into those,
        :mod:`~aero_sysid.sampling.gusts`) are 0.
        """
        return np.stack([np.zeros(len(index)) if n in GUST_INPUTS else self.get(n)[index]
                         for n in names], axis=1)


def read_truth(path: 'str | Path',
               topics: Sequence[str] = TRUTH_TOPICS) -> dict[str, TruthSeries]:
    """Read the simulator's truth topics (labelled Float64MultiArray) of a bag: topic → series.

    Raises:
        BagError: the bag cannot be read, lacks one of ``topics``, or a message's layout is bad
            or its labels change along the bag.
    """
    stamps: dict[str, list[float]] = {t: [] for t in topics}
    values: dict[str, list[np.ndarray]] = {t: [] for t in topics}
    labels: dict[str, tuple[Any, Any]] = {}
    for topic, log_time, msg in read_messages(path, topics=list(topics), require=topics):
        try:
            array = decode(msg)
        except InvalidMessage as exc:
            raise BagError(f'{path}: {topic} at {log_time} ns: {exc}') from None
        if labels.setdefault(topic, (array.rows, array.cols)) != (array.rows, array.cols):
            raise BagError(f'{path}: {topic} changes its labels at {log_time} ns')
        stamps[topic].append(log_time / NS_PER_S)
        values[topic].append(array.values)
    out = {}
    for topic in topics:
        rows, cols = labels.get(topic, ((), None))
        shape = (0, len(rows)) if cols is None else (0, len(rows), len(cols))
        out[topic] = TruthSeries(np.array(stamps[topic]),
                                 np.stack(values[topic]) if values[topic] else np.zeros(shape),
                                 rows, cols)
    return out

