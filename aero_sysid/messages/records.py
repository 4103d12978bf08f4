"""Incoming messages → validated, frame-converted records; per-topic stamp checks.

Messages are duck-typed: rclpy messages and rosbags typestore messages have the same attribute
names, so both are accepted. Every fault is an :class:`~aero_sysid.errors.InvalidMessage` whose
``reason`` is a counter key and whose ``detail`` names the topic, field or joint; nothing else
escapes :func:`parse`.

A record is the stamp (integer ns, exact) and a flat float vector whose layout per kind is given
by :data:`FIELDS`. Vectors are converted from REP-103 base_link (FLU) to aerospace body axes (FRD)
here, once, with :mod:`aero_sysid.messages.frames`.
"""

import math
import operator
import struct
from typing import Any, NamedTuple, Sequence

import numpy as np

from aero_sysid.errors import InvalidMessage
from aero_sysid.messages import cdr, frames

KINDS = ('imu', 'odom', 'controls', 'air_velocity', 'thrust', 'mass', 'static_temperature',
         'static_pressure')
# Slow, held streams (the value of the latest record applies; never interpolated or awaited).
HELD_KINDS = ('mass', 'static_temperature', 'static_pressure')
CELSIUS_TO_KELVIN = 273.15

# Layout of Record.values per kind (controls: the required control names, in order).
FIELDS = {
    'imu': ('p', 'q', 'r', 'fx', 'fy', 'fz'),    # body rates rad/s, specific force m/s², FRD
    'odom': ('altitude', 'u', 'v', 'w'),         # altitude MSL m; ground velocity m/s, FRD
    'air_velocity': ('u', 'v', 'w'),             # air-relative velocity m/s, FRD
    'thrust': ('X', 'Y', 'Z', 'L', 'M', 'N'),    # propulsive force N, moment N·m about CG, FRD
    'mass': ('mass',),                           # kg (std_msgs/Float64: no stamp, see parse)
    'static_temperature': ('temperature',),      # K (the message's °C converted)
    'static_pressure': ('pressure',),            # Pa
}

NS_PER_S = 1_000_000_000
MAX_SEC = 2**31 - 1  # builtin_interfaces/Time.sec is an int32


class Record(NamedTuple):
    """One validated message: ``stamp_ns`` (header stamp, ns) and ``values`` laid out per kind."""

    kind: str
    stamp_ns: int
    values: np.ndarray  # (n_fields,)


# The message type of each kind (the interface's types; rosbag2 names).
MESSAGE_TYPES = {
    'imu': 'sensor_msgs/msg/Imu',
    'odom': 'nav_msgs/msg/Odometry',
    'controls': cdr.JOINT_STATE,
    'air_velocity': 'geometry_msgs/msg/Vector3Stamped',
    'thrust': 'geometry_msgs/msg/WrenchStamped',
    'mass': 'std_msgs/msg/Float64',
    'static_temperature': 'sensor_msgs/msg/Temperature',
    'static_pressure': 'sensor_msgs/msg/FluidPressure',
}
# The message fields each kind's record is built from, in order (controls: names, positions).
_FIELDS = {kind: cdr.FIELDS[t] for kind, t in MESSAGE_TYPES.items() if t in cdr.FIELDS}
_FIELDS['mass'] = ('data',)
_GETTERS = {kind: operator.attrgetter(*names) for kind, names in _FIELDS.items()}
_ONE_BY_ONE = ('controls',) + HELD_KINDS     # parsed message by message (low rate or no layout)
_F64 = {b'\x00\x01': struct.Struct('<d'), b'\x00\x00': struct.Struct('>d')}  # CDR LE, BE
_FLU_TO_FRD = np.diag(frames.FLU_TO_FRD)               # (3,) signs
_SIGNS = {'imu': np.tile(_FLU_TO_FRD, 2), 'air_velocity': _FLU_TO_FRD,
          'thrust': np.tile(_FLU_TO_FRD, 2)}
_ODOM_SIGNS = np.concatenate([[1.0], _FLU_TO_FRD])      # altitude, then the velocity
_MALFORMED = (AttributeError, TypeError, ValueError, OverflowError, IndexError, KeyError)


def parse(kind: str, msg: Any, control_names: Sequence[str] = ()) -> Record:
    """Validate one message of ``kind`` and convert it to a :class:`Record`.

    ``control_names`` are the JointState names the controls record must carry (in that order).
    Raises :class:`InvalidMessage` (and nothing else) for any unusable message: reasons
    'malformed', 'bad_stamp', 'zero_stamp', 'nan', 'zero_quaternion', 'joint_mismatch',
    'missing_control', 'bad_air_data' (temperature <= 0 K or pressure <= 0), 'bad_mass' (<= 0).
    A 'mass' message (std_msgs/Float64) has no header: its record's stamp is 0 and the caller
    gives it one (the sampler: the newest stamp it has accepted, so it applies from then on).
    """
    _check_kind(kind)
    try:
        numbers = ((msg.name, msg.position) if kind == 'controls'
                   else _GETTERS[kind](msg))
        if kind in HELD_KINDS:     # one field: attrgetter gives the value itself
            numbers = (numbers,)
        if kind == 'mass':
            return _record(kind, None, None, numbers, control_names)
        stamp = msg.header.stamp
        return _record(kind, stamp.sec, stamp.nanosec, numbers, control_names)
    except InvalidMessage:
        raise
    except _MALFORMED as exc:
        raise InvalidMessage('malformed', f'{type(exc).__name__}: {exc}') from None


def parse_serialised(kind: str, data: bytes, control_names: Sequence[str] = ()) -> Record:
    """:func:`parse` for a message still in its CDR bytes (a bag's or a raw subscription's).

    Reads only the fields the record needs (:mod:`aero_sysid.messages.cdr`), so it is several times
    faster than deserialising; the record and the rejections are those of :func:`parse`.
    """
    _check_kind(kind)
    try:
        if kind == 'mass':
            layout = _F64.get(bytes(data[:2]))
            if layout is None:
                raise ValueError(f'unknown CDR encapsulation {bytes(data[:2])!r}')
            return _record(kind, None, None, layout.unpack_from(data, 4), control_names)
        sec, nanosec, numbers = cdr.read_fields(MESSAGE_TYPES[kind], data)
        return _record(kind, sec, nanosec, numbers, control_names)
    except InvalidMessage:
        raise
    except _MALFORMED as exc:
        raise InvalidMessage('malformed', f'{type(exc).__name__}: {exc}') from None


def parse_serialised_many(kind: str, data: Sequence[bytes], control_names: Sequence[str] = ()
                          ) -> list['Record | InvalidMessage']:
    """:func:`parse_serialised` of each buffer; a rejected one is returned as its InvalidMessage.

    The fixed-layout kinds are decoded and checked all at once
    (:func:`aero_sysid.messages.cdr.read_many`); any message that is not plainly good there (a
    fault, a quaternion near the zero-norm limit, an unusual layout) goes through
    :func:`parse_serialised` itself, so every record and every rejection is the one parsing the
    messages one by one gives.
    """
    _check_kind(kind)
    if kind in _ONE_BY_ONE or not data:
        return [_parse_or_reason(kind, d, control_names) for d in data]
    ok, sec, nanosec, numbers = cdr.read_many(MESSAGE_TYPES[kind], data)
    ok &= (sec >= 0) & (nanosec < NS_PER_S) & ((sec > 0) | (nanosec > 0))
    ok &= np.isfinite(numbers).all(axis=1)
    if kind == 'odom':
        norm = np.sqrt(np.einsum('ij,ij->i', numbers[:, :4], numbers[:, :4]))
        ok &= norm > 2.0 * frames.MIN_QUATERNION_NORM    # at the limit: decided one by one
        values = numbers[:, 4:] * _ODOM_SIGNS
    else:
        values = numbers * _SIGNS[kind]
    stamps = (sec * NS_PER_S + nanosec).tolist()
    return [Record(kind, stamps[i], values[i]) if good
            else _parse_or_reason(kind, data[i], control_names)
            for i, good in enumerate(ok.tolist())]


def _parse_or_reason(kind: str, data: bytes,
                     control_names: Sequence[str]) -> 'Record | InvalidMessage':
    try:
        return parse_serialised(kind, data, control_names)
    except InvalidMessage as exc:
        return exc


def _check_kind(kind: str) -> None:
    if kind not in MESSAGE_TYPES:
        raise ValueError(f'unknown message kind {kind!r} (expected one of {", ".join(KINDS)})')


def _record(kind: str, sec: Any, nanosec: Any, numbers: Any,
            control_names: Sequence[str]) -> Record:
    """The record of one message's stamp and fields (``numbers`` in the order of _FIELDS)."""
    stamp = 0 if kind == 'mass' else _stamp_ns(sec, nanosec)
    if kind == 'controls':
        names, positions = numbers
        return Record(kind, stamp, _joint_positions(names, positions, control_names))
    values = _finite_array(numbers, _FIELDS[kind])
    if kind == 'odom':
        if math.sqrt(float(values[:4] @ values[:4])) < frames.MIN_QUATERNION_NORM:
            raise InvalidMessage('zero_quaternion', 'pose.pose.orientation has zero norm')
        return Record(kind, stamp, values[4:] * _ODOM_SIGNS)
    if kind in HELD_KINDS:
        return _held_record(kind, stamp, values)
    return Record(kind, stamp, values * _SIGNS[kind])


def _held_record(kind: str, stamp: int, values: np.ndarray) -> Record:
    """Mass (kg), static temperature (°C in, K out) or static pressure (Pa), checked > 0."""
    if kind == 'static_temperature':
        values = values + CELSIUS_TO_KELVIN
    if not values[0] > 0.0:
        reason, what = (('bad_mass', 'mass') if kind == 'mass' else
                        ('bad_air_data', 'temperature' if kind == 'static_temperature'
                         else 'fluid_pressure'))
        unit = {'mass': 'kg', 'temperature': 'K', 'fluid_pressure': 'Pa'}[what]
        raise InvalidMessage(reason, f'{what} {values[0]:g} {unit} is not positive')
    return Record(kind, stamp, values)


def stamp_ns(stamp: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``; rejects zero and invalid stamps."""
    return _stamp_ns(stamp.sec, stamp.nanosec)


def _stamp_ns(sec: Any, nanosec: Any) -> int:
    sec, nanosec = operator.index(sec), operator.index(nanosec)  # ints only
    if not 0 <= sec <= MAX_SEC or not 0 <= nanosec < NS_PER_S:
        raise InvalidMessage('bad_stamp', f'header.stamp sec={sec} nanosec={nanosec}')
    if sec == 0 and nanosec == 0:
        raise InvalidMessage('zero_stamp', 'header.stamp is zero (clock not set?)')
    return sec * NS_PER_S + nanosec


def _finite_array(numbers: Sequence[Any], names: Sequence[str]) -> np.ndarray:
    """``numbers`` as a float array; a text value is malformed, a NaN/Inf one 'nan' (named)."""
    try:
        if all(map(math.isfinite, numbers)):   # per element: no overflow, no text
            return np.array(numbers, dtype=float)
    except TypeError:
        pass
    for name, value in zip(names, numbers):   # the fault, named
        _finite(value, name)
    raise ValueError(f'expected {len(names)} numbers, got {numbers!r}')


def _finite(value: Any, name: str) -> float:
    if isinstance(value, (str, bytes)):
        raise TypeError(f'{name} is a {type(value).__name__}, not a number')
    number = float(value)
    if not math.isfinite(number):
        raise InvalidMessage('nan', f'{name} is {number}')
    return number


def _joint_positions(names: Sequence[Any], positions: Sequence[Any],
                     required: Sequence[str]) -> np.ndarray:
    names = list(names)
    positions = list(positions)
    if len(names) != len(positions):
        raise InvalidMessage('joint_mismatch', f'{len(names)} names '
                             f'({", ".join(repr(n) for n in names[:8]) or "none"}) but '
                             f'{len(positions)} positions')
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        if name in index:
            raise InvalidMessage('joint_mismatch', f'joint {name!r} appears twice')
        index[name] = i
    values = np.empty(len(required))
    for k, name in enumerate(required):
        if name not in index:
            have = ', '.join(str(n) for n in names) or 'none'
            raise InvalidMessage('missing_control', f'no joint {name!r} (joints: {have})')
        values[k] = _finite(positions[index[name]], f'position of joint {name!r}')
    return values


class StampGuard:
    """Per-topic stamp order and a bound on stamps ahead of the newest accepted one.

    ``check`` raises :class:`InvalidMessage` with reason 'out_of_order' (older than the previous
    accepted stamp on the same topic), 'duplicate' (equal to it) or 'future' (more than
    ``max_future_ns`` ahead of the newest stamp accepted on any topic); ``accept`` records it.
    """

    def __init__(self, max_future_ns: int) -> None:
        self.max_future_ns = int(max_future_ns)
        self._last: dict[str, int] = {}
        self._newest: 'int | None' = None

    def check(self, kind: str, stamp: int) -> None:
        """Raise InvalidMessage if ``stamp`` may not be accepted on ``kind`` now."""
        last = self._last.get(kind)
        if last is not None and stamp < last:
            raise InvalidMessage('out_of_order', f'stamp {stamp / NS_PER_S:.9f} s is older than '
                                 f'the previous {last / NS_PER_S:.9f} s')
        if last is not None and stamp == last:
            raise InvalidMessage('duplicate', f'stamp {stamp / NS_PER_S:.9f} s repeated')
        if self._newest is not None and stamp - self._newest > self.max_future_ns:
            raise InvalidMessage('future', f'stamp {stamp / NS_PER_S:.9f} s is '
                                 f'{(stamp - self._newest) / NS_PER_S:.3f} s ahead of the newest '
                                 'accepted stamp')

    def last(self, kind: str) -> 'int | None':
        """The latest stamp accepted on ``kind`` (None: none since the last reset)."""
        return self._last.get(kind)

    def accept(self, kind: str, stamp: int) -> None:
        """Record ``stamp`` as the latest accepted one on ``kind``."""
        self._last[kind] = stamp
        self._newest = stamp if self._newest is None else max(self._newest, stamp)

    def reset(self) -> None:
        """Forget every stamp (after a clock jump)."""
        self._last.clear()
        self._newest = None


class JumpDetector:
    """Tells a jump of the sender's clock (a bag looped without sim time) from stray stamps.

    A record the :class:`StampGuard` refuses as 'future', or as 'out_of_order' more than
    ``threshold_ns`` behind its topic's previous stamp, may be the first of a new timeline: it is
    held (:meth:`offer`) instead of dropped. Once ``confirm`` IMU records among the held ones
    form a stream (each later than the one before by at most ``max_step_ns``), the clock has
    jumped and :attr:`confirmed` is set; the caller resets and replays :meth:`take`. An IMU
    record accepted on the current timeline (:meth:`release`), an IMU record that breaks the
    stream, or more than ``MAX_HELD`` held records turn held records into strays, which
    :meth:`strays` hands back to be counted as the rejections they are. A single bad stamp
    therefore never resets anything.
    """

    MAX_HELD = 64

    def __init__(self, threshold_ns: int, max_step_ns: int, confirm: int = 3) -> None:
        self.threshold_ns = int(threshold_ns)
        self.max_step_ns = int(max_step_ns)
        self.confirm = int(confirm)
        self._held: list[tuple[Record, InvalidMessage]] = []
        self._chain: list[int] = []   # stamps of the held IMU records that form a stream
        self._strays: list[tuple[Record, InvalidMessage]] = []

    @property
    def confirmed(self) -> bool:
        """Whether the held records show a jump (then :meth:`take` them)."""
        return len(self._chain) >= self.confirm

    def offer(self, record: Record, refusal: InvalidMessage, last_ns: 'int | None') -> bool:
        """Hold ``record``, refused by the guard, if it may start a new timeline; True if held.

        ``last_ns`` is the previous stamp accepted on the record's topic.
        """
        behind = None if last_ns is None else last_ns - record.stamp_ns
        if not (refusal.reason == 'future' or (
                refusal.reason == 'out_of_order' and behind is not None
                and behind > self.threshold_ns)):
            return False
        if record.kind == 'imu':
            if self._chain and not 0 < record.stamp_ns - self._chain[-1] <= self.max_step_ns:
                self.release()
            self._chain.append(record.stamp_ns)
        self._held.append((record, refusal))
        if len(self._held) > self.MAX_HELD:
            oldest = self._held.pop(0)
            self._strays.append(oldest)
            if oldest[0].kind == 'imu':
                self._chain.pop(0)
        return True

    def take(self) -> list[Record]:
        """The held records, in arrival order, for replay after a reset; forgets them."""
        records = [record for record, _ in self._held]
        self._held, self._chain = [], []
        return records

    def release(self) -> None:
        """The held records were strays (the current timeline goes on)."""
        if self._held:
            self._strays += self._held
            self._held, self._chain = [], []

    def strays(self) -> list[tuple[Record, InvalidMessage]]:
        """Records found to be strays since the previous call, with their refusals."""
        if not self._strays:
            return []
        out, self._strays = self._strays, []
        return out
