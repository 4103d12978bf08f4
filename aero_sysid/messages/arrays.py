"""Labelled ``std_msgs/Float64MultiArray`` arrays: the coefficient and derivative message form.

A 1-D array (``coefficients``, ``truth/coefficients``, ``truth/inputs``, ``samples``) has one
dimension whose label is the comma-separated list of element names. A 2-D array (``derivatives``,
``truth/derivatives``) is row-major: ``dim[0]`` labels the rows (coefficients) and ``dim[1]`` the
columns (inputs); sizes and strides follow the MultiArrayLayout convention.

Works with both rclpy message classes and rosbags typestore classes: the message types are passed
in as a :class:`MessageTypes` triple, so this module imports neither.
"""

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Optional

import numpy as np

from aero_sysid.errors import InvalidMessage


class MessageTypes(NamedTuple):
    """The three std_msgs classes a labelled array is built from."""

    array: Callable[..., Any]       # std_msgs/msg/Float64MultiArray
    layout: Callable[..., Any]      # std_msgs/msg/MultiArrayLayout
    dimension: Callable[..., Any]   # std_msgs/msg/MultiArrayDimension


@dataclass(frozen=True)
class LabelledArray:
    """Values with names: ``values`` has shape (rows,) or (rows, cols)."""

    values: np.ndarray
    rows: tuple[str, ...]
    cols: Optional[tuple[str, ...]] = None

    def __post_init__(self) -> None:
        rows = len(self.rows)
        expected = (rows,) if self.cols is None else (rows, len(self.cols))
        if np.shape(self.values) != expected:
            raise ValueError(f'values of shape {np.shape(self.values)} '
                             f'do not match labels {expected}')

    def get(self, row: str, col: Optional[str] = None) -> float:
        """One element by name, e.g. ``get('Cm', 'alpha')`` for Cm_α."""
        i = self.rows.index(row)
        if col is None:
            return float(self.values[i])
        if self.cols is None:
            raise KeyError('a 1-D array has no columns')
        return float(self.values[i, self.cols.index(col)])


def _split(label: str) -> tuple[str, ...]:
    return tuple(name.strip() for name in label.split(',')) if label else ()


def encode(array: LabelledArray, types: MessageTypes) -> Any:
    """Build a Float64MultiArray message carrying ``array`` with its labelled layout."""
    values = np.ascontiguousarray(array.values, dtype=np.float64)
    if array.cols is None:
        n_rows = len(array.rows)
        dims = [types.dimension(label=','.join(array.rows), size=n_rows, stride=n_rows)]
    else:
        n_rows, n_cols = len(array.rows), len(array.cols)
        dims = [types.dimension(label=','.join(array.rows), size=n_rows, stride=n_rows * n_cols),
                types.dimension(label=','.join(array.cols), size=n_cols, stride=n_cols)]
    return types.array(layout=types.layout(dim=dims, data_offset=0), data=values.reshape(-1))


def decode(msg: Any) -> LabelledArray:
    """Parse a labelled Float64MultiArray; raises :class:`InvalidMessage` on a bad layout."""
    dims = list(msg.layout.dim)
    data = np.asarray(msg.data, dtype=np.float64)
    offset = int(msg.layout.data_offset)
    if len(dims) not in (1, 2):
        raise InvalidMessage('layout', f'expected 1 or 2 dimensions, got {len(dims)}')
    rows = _split(dims[0].label)
    if len(rows) != dims[0].size:
        raise InvalidMessage('layout', f'{len(rows)} row labels for size {dims[0].size}')
    if len(dims) == 1:
        if data.size < offset + len(rows):
            raise InvalidMessage('layout', f'{data.size} values for {len(rows)} labels')
        return LabelledArray(data[offset:offset + len(rows)].copy(), rows)
    cols = _split(dims[1].label)
    if len(cols) != dims[1].size:
        raise InvalidMessage('layout', f'{len(cols)} column labels for size {dims[1].size}')
    n = len(rows) * len(cols)
    if data.size < offset + n:
        raise InvalidMessage('layout', f'{data.size} values for a {len(rows)}x{len(cols)} array')
    return LabelledArray(data[offset:offset + n].reshape(len(rows), len(cols)).copy(), rows, cols)


def rosbags_types(typestore: Any) -> MessageTypes:
    """The std_msgs array classes of a rosbags typestore."""
    t = typestore.types
    return MessageTypes(t['std_msgs/msg/Float64MultiArray'], t['std_msgs/msg/MultiArrayLayout'],
                        t['std_msgs/msg/MultiArrayDimension'])


class ArraySerialiser:
    """CDR bytes of labelled arrays with fixed labels, without building a message per array.

    Everything before the values (the layout with its labels, the value count) is the same for
    every array with these ``rows`` and ``cols``; it is serialised once through ``serialise``
    (e.g. a rosbags typestore's ``serialize_cdr`` of the :func:`encode` message) and each array's
    values are appended as little-endian float64, which is what ``serialise`` itself writes.

    Raises:
        ValueError: ``serialise`` does not end the bytes with the values (a foreign encoder).
    """

    def __init__(self, rows: tuple[str, ...], cols: Optional[tuple[str, ...]],
                 types: MessageTypes, serialise: Callable[[Any], bytes]) -> None:
        self.shape = (len(rows),) if cols is None else (len(rows), len(cols))
        probe = np.arange(1, 1 + int(np.prod(self.shape)), dtype='<f8').reshape(self.shape) / 8
        data = bytes(serialise(encode(LabelledArray(probe, rows, cols), types)))
        tail = probe.tobytes()
        prefix = data[:-len(tail)]
        count = (len(tail) // 8).to_bytes(4, 'little')
        padded = prefix.endswith(count + bytes(4)) and (len(prefix) - 4) % 8 == 0
        if data[:2] != b'\x00\x01' or not data.endswith(tail) \
                or not (prefix.endswith(count) and (len(prefix) - 4) % 8 == 0 or padded):
            raise ValueError('the serialiser does not write little-endian CDR ending in the '
                             'values')
        self._prefix = prefix

    def __call__(self, values: np.ndarray) -> bytes:
        """The CDR bytes of the Float64MultiArray carrying ``values`` (``shape``)."""
        values = np.asarray(values)
        if values.shape != self.shape:
            raise ValueError(f'values of shape {values.shape}, expected {self.shape}')
        return self._prefix + values.astype('<f8', copy=False).tobytes()
