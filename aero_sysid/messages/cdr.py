"""CDR bytes without message objects: state messages read, diagnostic statuses written.

A rosbag2 file and an rclpy subscription with ``raw=True`` both hand over a message as its CDR
bytes (4-byte encapsulation header, then the payload aligned to its own start, XCDR1 rules:
each primitive aligned to its size). Deserialising a whole ``nav_msgs/Odometry`` into objects
costs far more than reading the eight numbers the sampler needs from it, so this module walks
the bytes of the five state types of the interface and returns only those: the header stamp and
a tuple of floats in the order of :data:`FIELDS` (for ``sensor_msgs/JointState``: the names and
positions). Little- and big-endian payloads are both read.

Every fault (a short buffer, a bad string, an unknown encapsulation) raises ``ValueError``;
:func:`aero_sysid.messages.records.parse_serialised` turns it into a 'malformed' rejection.

The other way, :func:`diagnostic_status` writes the little-endian bytes of a
``diagnostic_msgs/DiagnosticStatus`` (one per estimate in a replayed bag) directly.
"""

import struct
from typing import Mapping, Sequence, Union

import numpy as np

# Numeric fields read per message type, in order (names as in the message definition).
FIELDS = {
    'sensor_msgs/msg/Imu': ('angular_velocity.x', 'angular_velocity.y', 'angular_velocity.z',
                            'linear_acceleration.x', 'linear_acceleration.y',
                            'linear_acceleration.z'),
    'nav_msgs/msg/Odometry': ('pose.pose.orientation.x', 'pose.pose.orientation.y',
                              'pose.pose.orientation.z', 'pose.pose.orientation.w',
                              'pose.pose.position.z', 'twist.twist.linear.x',
                              'twist.twist.linear.y', 'twist.twist.linear.z'),
    'geometry_msgs/msg/Vector3Stamped': ('vector.x', 'vector.y', 'vector.z'),
    'geometry_msgs/msg/WrenchStamped': ('wrench.force.x', 'wrench.force.y', 'wrench.force.z',
                                        'wrench.torque.x', 'wrench.torque.y', 'wrench.torque.z'),
    'sensor_msgs/msg/Temperature': ('temperature',),
    'sensor_msgs/msg/FluidPressure': ('fluid_pressure',),
}
JOINT_STATE = 'sensor_msgs/msg/JointState'
ODOMETRY = 'nav_msgs/msg/Odometry'

# After the header (and Odometry's child_frame_id): the float64 block and the indices of FIELDS
# in it. Imu: orientation 4, covariance 9, angular_velocity 3, covariance 9, linear_acceleration
# 3, covariance 9. Odometry: position 3, orientation 4, covariance 36, linear 3, angular 3,
# covariance 36.
_BODIES = {
    'sensor_msgs/msg/Imu': (37, (13, 14, 15, 25, 26, 27)),
    ODOMETRY: (85, (3, 4, 5, 6, 2, 43, 44, 45)),
    'geometry_msgs/msg/Vector3Stamped': (3, (0, 1, 2)),
    'geometry_msgs/msg/WrenchStamped': (6, (0, 1, 2, 3, 4, 5)),
    'sensor_msgs/msg/Temperature': (2, (0,)),       # temperature, variance
    'sensor_msgs/msg/FluidPressure': (2, (0,)),     # fluid_pressure, variance
}
_ENCAPSULATION = {b'\x00\x01': '<', b'\x00\x00': '>'}  # CDR_LE, CDR_BE
_HEADER_BYTES = 4

Numbers = tuple[float, ...]
Joints = tuple[list[str], Numbers]
Fields = tuple[int, int, Union[Numbers, Joints]]


_STAMP = {order: struct.Struct(order + 'iiI') for order in '<>'}   # sec, nanosec, len(frame_id)
_U32 = {order: struct.Struct(order + 'I') for order in '<>'}
_BLOCKS = {(t, order): struct.Struct(f'{order}{count}d')
           for t, (count, _) in _BODIES.items() for order in '<>'}


class _Cursor:
    """A read position in one CDR payload (``pos`` is relative to the payload's start)."""

    __slots__ = ('data', 'end', 'order', 'pos')

    def __init__(self, data: bytes) -> None:
        order = _ENCAPSULATION.get(bytes(data[:2]))
        if order is None:
            raise ValueError(f'unknown CDR encapsulation {bytes(data[:2])!r}')
        self.data, self.order, self.pos, self.end = data, order, 0, len(data) - _HEADER_BYTES

    def _take(self, size: int, count: int = 1) -> int:
        """Align to ``size``, reserve ``count`` items of it; the absolute offset of the first."""
        self.pos += -self.pos % size
        start = self.pos
        self.pos += size * count
        if self.pos > self.end:
            raise ValueError(f'message ends at byte {self.end}, needs {self.pos}')
        return start + _HEADER_BYTES

    def u32(self) -> int:
        return _U32[self.order].unpack_from(self.data, self._take(4))[0]

    def string(self) -> str:
        size = self.u32()
        if size == 0:
            raise ValueError('string without its terminating NUL')
        at = self._take(1, size)
        return bytes(self.data[at:at + size - 1]).decode()

    def doubles(self, count: int) -> Numbers:
        if count == 0:       # no element, so no alignment padding either
            return ()
        return struct.unpack_from(f'{self.order}{count}d', self.data, self._take(8, count))

    def block(self, msgtype: str) -> Numbers:
        """The float64 block of a fixed-layout message type (see _BODIES)."""
        layout = _BLOCKS[msgtype, self.order]
        return layout.unpack_from(self.data, self._take(8, layout.size // 8))

    def skip_string(self) -> None:
        size = self.u32()
        if size == 0:
            raise ValueError('string without its terminating NUL')
        self._take(1, size)

    def stamp(self) -> tuple[int, int]:
        """``std_msgs/Header``: the stamp (sec, nanosec); the frame_id is skipped."""
        sec, nanosec, size = _STAMP[self.order].unpack_from(self.data, self._take(4, 3))
        if size == 0:
            raise ValueError('frame_id without its terminating NUL')
        self._take(1, size)
        return sec, nanosec


def read_fields(msgtype: str, data: bytes) -> Fields:
    """``(sec, nanosec, numbers)`` of one serialised state message of type ``msgtype``.

    ``numbers`` holds :data:`FIELDS` ``[msgtype]`` in order; for a JointState it is
    ``(names, positions)``. Raises ValueError for a buffer that is not such a message.
    """
    cursor = _Cursor(data)
    sec, nanosec = cursor.stamp()
    if msgtype == JOINT_STATE:
        names = [cursor.string() for _ in range(cursor.u32())]
        positions = cursor.doubles(cursor.u32())
        cursor.doubles(cursor.u32())   # velocity and effort: unused, but must be intact
        cursor.doubles(cursor.u32())
        return sec, nanosec, (names, positions)
    body = _BODIES.get(msgtype)
    if body is None:
        raise ValueError(f'not a state message type: {msgtype}')
    if msgtype == ODOMETRY:
        cursor.skip_string()           # child_frame_id
    block = cursor.block(msgtype)
    return sec, nanosec, tuple(block[i] for i in body[1])


def read_many(msgtype: str, data: Sequence[bytes]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`read_fields` of many messages of one fixed-layout type at once (not JointState).

    Returns ``ok`` (N,) bool, ``sec`` (N,), ``nanosec`` (N,) int64 and ``numbers`` (N, fields)
    float64. Only little-endian buffers whose strings and float64 block sit where
    :func:`read_fields` would find them are read here (``ok``); the other rows are undefined and
    must be read one by one with :func:`read_fields`, which also says what is wrong with them.
    """
    count, index = _BODIES[msgtype]
    n = len(data)
    ok = np.zeros(n, dtype=bool)
    sec, nanosec = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    numbers = np.zeros((n, len(index)))
    rows_by_size: dict[int, list[int]] = {}
    for i, d in enumerate(data):
        rows_by_size.setdefault(len(d), []).append(i)
    for size, rows in rows_by_size.items():
        start = size - 8 * count                # raw offset of the block: it ends the message
        if start < _HEADER_BYTES + 16:
            continue
        buf = np.frombuffer(b''.join(data[i] for i in rows), dtype=np.uint8).reshape(-1, size)
        end = _HEADER_BYTES + 12 + _u32_at(buf, np.full(len(rows), _HEADER_BYTES + 8))
        good = (buf[:, 0] == 0) & (buf[:, 1] == 1) & (end > _HEADER_BYTES + 12)
        if msgtype == ODOMETRY:                 # child_frame_id: aligned length, then text
            at = end + (-(end - _HEADER_BYTES) % 4)
            good &= at + 4 <= start
            end = at + 4 + _u32_at(buf, np.minimum(at, size - 4))
            good &= end > at + 4
        good &= end + (-(end - _HEADER_BYTES) % 8) == start
        header = np.ascontiguousarray(buf[:, 4:12]).view('<i4')
        block = np.ascontiguousarray(buf[:, start:]).view('<f8')
        ok[rows] = good
        sec[rows] = header[:, 0]
        nanosec[rows] = header[:, 1].view('<u4')
        numbers[rows] = block[:, list(index)]
    return ok, sec, nanosec, numbers


def _u32_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The little-endian uint32 at raw byte ``offsets[i]`` of each row ``buf[i]``, as int64."""
    at = offsets.astype(np.int64)[:, None] + np.arange(4)
    raw = np.take_along_axis(buf, np.minimum(at, buf.shape[1] - 1), axis=1)
    return np.ascontiguousarray(raw).view('<u4')[:, 0].astype(np.int64)


def diagnostic_status(level: int, name: str, message: str, hardware_id: str,
                      values: Mapping[str, str]) -> bytes:
    """Little-endian CDR bytes of a ``diagnostic_msgs/msg/DiagnosticStatus``."""
    out = bytearray(b'\x00\x01\x00\x00')
    out.append(level)                   # byte
    for text in (name, message, hardware_id):
        _put_string(out, text)
    _put_u32(out, len(values))          # sequence<KeyValue>
    for key, value in values.items():
        _put_string(out, key)
        _put_string(out, value)
    return bytes(out)


def _put_u32(out: bytearray, number: int) -> None:
    out += bytes(-(len(out) - _HEADER_BYTES) % 4)
    out += number.to_bytes(4, 'little')


def _put_string(out: bytearray, text: str) -> None:
    data = text.encode() + b'\x00'
    _put_u32(out, len(data))
    out += data
