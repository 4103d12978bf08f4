"""The coefficient sampler: flight-data messages in, (model inputs, measured coefficients) out.

:class:`CoefficientSampler` is the streaming form a node feeds message by message (rclpy or
rosbags messages, duck-typed); :func:`sample_bag` runs it over a recorded bag in log-time order.
The pipeline: :mod:`~aero_sysid.messages.records` (validation, FLU → FRD) →
:mod:`~aero_sysid.sampling.alignment` (stamps onto the IMU clock) → air-data limits →
:mod:`~aero_sysid.sampling.differentiation` (ṗ, q̇, ṙ, α̇) → :mod:`~aero_sysid.sampling.kinematics`
(inputs and coefficients). A bad message or sample is counted in
:attr:`CoefficientSampler.counters` under its reason, never raised.
"""

from bisect import bisect_right
from collections import Counter
from dataclasses import dataclass, replace
import itertools
import math
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Collection, Iterable, Iterator, Mapping, Optional, Sequence

import numpy as np

from aero_sysid.errors import BagError, ConfigError, InvalidMessage
from aero_sysid.messages.bagio import bag_topics, read_messages
from aero_sysid.messages.records import (
    HELD_KINDS,
    JumpDetector,
    KINDS,
    NS_PER_S,
    parse,
    parse_serialised,
    parse_serialised_many,
    Record,
    StampGuard,
)
from aero_sysid.messages.topics import find_topic, state_topics, TopicNames
from aero_sysid.sampling import kinematics
from aero_sysid.sampling.alignment import AlignedState, INTERPOLATIONS, StampAligner
from aero_sysid.sampling.atmosphere import density_from_air_data, GRAVITY
from aero_sysid.sampling.differentiation import (
    MODES,
    odd_window,
    smooth,
    smoothing_gain,
    StreamingDifferentiator,
)
from aero_sysid.sampling.gusts import GustRateFilter, roll_gust_exposure
from aero_sysid.sampling.rates import stream_periods
from aero_sysid.sampling.samples import (
    ALL_COEFFICIENTS,
    CONTROL_INPUTS,
    DEFAULT_COEFFICIENTS,
    DEFAULT_INPUTS,
    FLAG_AIR_DATA,
    FLAG_AIR_VELOCITY,
    FLAG_MASS,
    FLAG_THRUST,
    GUST_INPUTS,
    MODEL_INPUTS,
    Sample,
    SampleSet,
)
from aero_sysid.sampling.vehicle import SensorGeometry, Vehicle

DEFAULT_TOPICS = {kind: kind for kind in KINDS}
CHUNK = 4096   # messages a bag is sampled by at a time (add_many)
_ACCEPTED = {kind: f'accepted_{kind}' for kind in KINDS}   # counter keys
# Offline (fit, samples, inspect) defaults of the settings a parameter file does not set: the
# centred differentiator over 0.08 s (9 samples at 100 Hz, as the training default), a largest
# gap of 2.5 periods of the slowest aligned stream (one lost record is bridged, two are not),
# both resolved from the bag's measured rates (:meth:`SamplerConfig.resolved`), and inputs and
# coefficients smoothed over 0.2 s (see ``smoothing_s``; the cubic's -3 dB point is near 5 Hz,
# above the rigid-body modes of the aircraft flown here). Measured (seed 0, the JSBSim study's
# noisy flights, median relative error of OLS for alpha < 10 deg, without / with): calm air
# T37 CL_alpha 0.12 / 0.026, pa28 Cm_q_hat 0.033 / 0.034, A4 Cn_beta 0.058 / 0.023; moderate
# turbulence pa28 Cm_alpha 0.18 / 0.061, A4 Cn_r_hat 1.02 / 0.50 (docs/results.md). Offline
# samples with p_hat also carry the roll gust's exposure (``roll_gust``), for the fit's σ.
OFFLINE_DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {'differentiator': 'centred', 'window_s': 0.08, 'gap_periods': 2.5, 'smoothing_s': 0.2,
     'roll_gust': True})
# A setting the file gives explicitly keeps its meaning: window (samples) or max_gap (s) set in
# the file switch the corresponding seconds/periods default off.
_SUPERSEDES = {'window_s': ('window', 'window_s'), 'gap_periods': ('max_gap', 'gap_periods'),
               'differentiator': ('differentiator',), 'smoothing_s': ('smoothing_s',),
               'roll_gust': ('roll_gust',)}
# Degree of the smoothing polynomial (``smoothing_s``): a cubic passes a manoeuvre's curvature
# and inflection within the window.
SMOOTHING_ORDER = 3


@dataclass(frozen=True)
class SamplerConfig:
    """What the sampler computes and what it rejects (SI units, angles in rad).

    ``inputs``/``coefficients``: names (see :mod:`aero_sysid.sampling.samples`); a control input is
    read from the JointState of the same name. ``differentiator``: 'causal' (no delay, live) or
    'centred' (``(window - 1) / 2`` samples of delay, offline); ``window`` (odd, samples) and
    ``order`` (polynomial degree) of the Savitzky–Golay fit. ``interpolation`` of the slower
    streams onto the IMU stamps: 'linear' or 'cubic' (more accurate, one more record of
    latency; see :mod:`aero_sysid.sampling.alignment`). ``max_gap``: s between a sample and the
    records interpolated onto it (also the largest gap a differentiator window spans);
    ``max_future``: s a stamp may lead the newest accepted one; ``max_wait``: s of data time a
    sample waits for a silent stream; ``jump_threshold``: s a topic's stamp may step back
    before, confirmed by the IMU stream, it is taken as a jump of the sender's clock (a bag
    looped without sim time: the sampler resets, counted 'time_jump'; see
    :class:`~aero_sysid.messages.records.JumpDetector`). Samples below ``min_airspeed`` (m/s) or
    ``min_dynamic_pressure`` (Pa), or beyond ``max_alpha``/``max_beta``, are dropped; so are IMU
    messages whose specific force exceeds ``max_specific_force`` (m/s², a glitch no airframe
    survives; only checked when computing coefficients, which use it).
    ``window_s`` (s, > 0) and ``gap_periods`` (> 0) state the window and the largest gap
    relative to the recorder instead: the window spanning ``window_s`` at the measured IMU rate
    (odd, at least ``order + 2`` samples) and ``max_gap`` = ``gap_periods`` × the median period
    of the slowest aligned stream; 0 (the default) uses ``window``/``max_gap`` as given. A config
    using either is resolved with :meth:`resolved` from the measured rates before sampling.
    ``roll_gust`` (offline): samples with p̂ as an input and coefficients carry the roll gust's
    exposure (:func:`~aero_sysid.sampling.gusts.roll_gust_exposure`, from the measured wind),
    from which the uncertainty model predicts the bias of the p̂ slopes; off for air without
    rotational gusts (the package's own simulator). ``smoothing_s`` (s, offline:
    :func:`sample_bag`; 0 = none): each input and coefficient of
    the samples is replaced by the value of the cubic fitted over that span of samples around it
    (:func:`~aero_sysid.sampling.differentiation.smooth`, zero phase, per run of samples no more
    than ``max_gap`` apart). Inputs and coefficients pass through the same filter, so a linear
    relation between them is kept while the sensor noise of both (noise on the inputs biases
    every slope toward zero) is cut. The streaming :class:`CoefficientSampler` (the live nodes,
    ``replay``) does not smooth: its samples are used as they come.
    ``with_coefficients=False``: inputs only (differentiation only if 'alpha_dot_hat' is an
    input). The rotational-gust inputs make ``air_velocity``
    required (they are the measured wind's).
    ``use_air_velocity``/``use_thrust``: require the optional topic (True), ignore it (False), or
    use it from its first message on (None). With None and coefficients, the first ``max_gap``
    of data time waits for the topic, so a topic stamped like the IMU is used from the first
    training sample on (inputs only, for live estimates, do not wait).
    """

    inputs: tuple[str, ...] = DEFAULT_INPUTS
    coefficients: tuple[str, ...] = DEFAULT_COEFFICIENTS
    differentiator: str = 'causal'
    # 11 samples, cubic: on the shipped 100 Hz baseline flight the centred Cm error is 6e-4
    # noise-free (a quadratic over 9 samples: 2e-3) with NRMS 0.05 under realistic noise.
    window: int = 11
    order: int = 3
    interpolation: str = 'linear'
    max_gap: float = 0.1
    max_future: float = 5.0
    max_wait: float = 1.0
    jump_threshold: float = 2.0
    min_airspeed: float = 5.0
    max_alpha: float = math.radians(45.0)
    max_beta: float = math.radians(30.0)
    min_dynamic_pressure: float = 10.0
    max_specific_force: float = 20.0 * GRAVITY
    with_coefficients: bool = True
    use_air_velocity: Optional[bool] = None
    use_thrust: Optional[bool] = None
    window_s: float = 0.0
    gap_periods: float = 0.0
    smoothing_s: float = 0.0
    roll_gust: bool = False

    def __post_init__(self) -> None:
        for name in ('inputs', 'coefficients'):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f'sampler.{name} must be a list of names, got {value!r}')
            object.__setattr__(self, name, tuple(value))
        _check_names('inputs', self.inputs, MODEL_INPUTS)
        if self.gust_inputs and self.use_air_velocity is False:
            raise ConfigError(f'sampler.inputs {", ".join(self.gust_inputs)} need the wind, '
                              'which needs air_velocity (sampler.air_velocity is ignore)')
        _check_names('coefficients', self.coefficients, ALL_COEFFICIENTS)
        if self.differentiator not in MODES:
            raise ConfigError(f'sampler.differentiator must be one of {", ".join(MODES)}, '
                              f'got {self.differentiator!r}')
        if self.interpolation not in INTERPOLATIONS:
            raise ConfigError(f'sampler.interpolation must be one of {", ".join(INTERPOLATIONS)}, '
                              f'got {self.interpolation!r}')
        for name in ('window', 'order'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f'sampler.{name} must be an integer, got {value!r}')
        if self.order < 1:
            raise ConfigError(f'sampler.order must be >= 1 to give a slope, got {self.order}')
        if self.window % 2 == 0 or self.window < self.order + 2:
            raise ConfigError(f'sampler.window must be odd and >= order + 2 = {self.order + 2}, '
                              f'got {self.window}')
        positive = ('max_gap', 'max_future', 'max_wait', 'jump_threshold', 'min_airspeed',
                    'max_alpha', 'max_beta', 'max_specific_force')
        for name in positive + ('min_dynamic_pressure', 'window_s', 'gap_periods',
                                'smoothing_s'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) \
                    or not math.isfinite(value) or value < 0 or (name in positive and value == 0):
                raise ConfigError(f'sampler.{name} must be a finite number > 0'
                                  f'{" (or 0)" if name not in positive else ""}, got {value!r}')
        if 0.0 < self.gap_periods < 1.0:
            raise ConfigError('sampler.gap_periods must be >= 1 (a gap is at least one period), '
                              f'got {self.gap_periods!r}')
        if self.max_alpha > math.pi or self.max_beta > math.pi / 2:
            raise ConfigError('sampler.max_alpha must be <= pi and sampler.max_beta <= pi/2')
        for name in ('with_coefficients', 'use_air_velocity', 'use_thrust'):
            value = getattr(self, name)
            if not (isinstance(value, bool) or (value is None and name != 'with_coefficients')):
                raise ConfigError(f'sampler.{name} must be true or false, got {value!r}')
        if self.with_coefficients and not self.coefficients:
            raise ConfigError('sampler.coefficients is empty')

    @property
    def control_names(self) -> tuple[str, ...]:
        """The inputs read from the controls JointState, in input order."""
        return tuple(n for n in self.inputs if n in CONTROL_INPUTS)

    @property
    def gust_inputs(self) -> tuple[str, ...]:
        """The rotational-gust inputs asked for (:mod:`~aero_sysid.sampling.gusts`)."""
        return tuple(n for n in self.inputs if n in GUST_INPUTS)

    @property
    def needs_air_velocity(self) -> bool:
        """Whether ``air_velocity`` is required: asked for, or the gust inputs' wind."""
        return self.use_air_velocity is True or bool(self.gust_inputs)

    @property
    def differentiates(self) -> bool:
        """Whether samples need ṗ, q̇, ṙ or α̇ (the differentiator's delay).

        The rotational-gust inputs do not: their lags take the wind's change between
        consecutive samples (:class:`~aero_sysid.sampling.gusts.GustRateFilter`).
        """
        return self.with_coefficients or 'alpha_dot_hat' in self.inputs

    @property
    def needs_rates(self) -> bool:
        """Whether ``window_s``/``gap_periods`` wait to be resolved from measured rates."""
        return self.window_s > 0.0 or self.gap_periods > 0.0

    def resolved(self, periods: Mapping[str, float]) -> 'SamplerConfig':
        """This config with ``window``/``max_gap`` in samples/s for the measured ``periods``.

        ``periods``: kind → median period (s) of each stream the sampler aligns ('imu' needed;
        the held air-data and mass streams are never interpolated, so they do not count).
        ``max_wait`` is raised to ``max_gap`` if it is shorter. Raises ConfigError without an IMU
        period.
        """
        if not self.needs_rates:
            return self
        imu = periods.get('imu')
        if imu is None or not math.isfinite(imu) or imu <= 0.0:
            raise ConfigError('sampler.window_s/gap_periods: the IMU rate is unknown (fewer than '
                              'two IMU messages)')
        changes: dict[str, Any] = {'window_s': 0.0, 'gap_periods': 0.0}
        if self.window_s > 0.0:
            changes['window'] = odd_window(self.window_s, imu, self.order)
        if self.gap_periods > 0.0:
            slowest = max(p for k, p in periods.items()
                          if k not in HELD_KINDS and math.isfinite(p))
            changes['max_gap'] = self.gap_periods * slowest
            changes['max_wait'] = max(self.max_wait, changes['max_gap'])
        return replace(self, **changes)


def offline_config(config: SamplerConfig, explicit: Collection[str]) -> SamplerConfig:
    """``config`` with :data:`OFFLINE_DEFAULTS` for what the parameter file does not set.

    ``explicit``: the ``sampler.*`` names (without the prefix) the file sets; setting ``window``
    keeps the window in samples, setting ``max_gap`` keeps the gap in seconds.
    """
    changes = {name: value for name, value in OFFLINE_DEFAULTS.items()
               if not any(k in explicit for k in _SUPERSEDES[name])}
    return replace(config, **changes) if changes else config


def _optional_streams(config: SamplerConfig) -> dict[str, Optional[bool]]:
    """Optional aligned kind → required (True), ignored (False) or used once seen (None)."""
    return {'air_velocity': True if config.needs_air_velocity else config.use_air_velocity,
            'thrust': config.use_thrust if config.with_coefficients else False}


def used_kinds(config: SamplerConfig) -> frozenset[str]:
    """The message kinds a sampler with ``config`` uses (others are counted as ignored)."""
    optional = _optional_streams(config)
    return frozenset({'imu', 'odom', *(['controls'] if config.control_names else []),
                      *(k for k, use in optional.items() if use is not False), *HELD_KINDS})


def _check_names(field: str, names: tuple[str, ...], known: tuple[str, ...]) -> None:
    if not names and field == 'inputs':
        raise ConfigError('sampler.inputs is empty')
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f'sampler.{field}: unknown name(s) {", ".join(unknown)} '
                          f'(known: {", ".join(known)})')
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f'sampler.{field}: repeated name(s) {", ".join(repeated)}')


@dataclass(frozen=True)
class _AirData:
    airspeed: float      # m/s
    alpha: float         # rad
    beta: float          # rad
    dynamic_pressure: float  # Pa
    flags: int           # FLAG_AIR_VELOCITY, FLAG_AIR_DATA of the sample
    wind: Optional[tuple[float, float, float]]  # body FRD (m/s): velocity over ground minus
    # air velocity, NaN without a measured air velocity; None when neither a gust input nor
    # the roll-gust exposure needs it


class CoefficientSampler:
    """Streaming inverse kinematics over duck-typed ROS messages.

    Feed every message with :meth:`add` (kind: 'imu', 'odom', 'controls', 'air_velocity',
    'thrust', 'mass', 'static_temperature', 'static_pressure'); it returns the samples that
    became complete, in stamp order. The held streams (mass, static air data) are never waited
    for: a sample uses the latest record stamped at or before it (a mass message, which has no
    stamp, is stamped with the newest stamp accepted before it, so it applies from its arrival,
    which in a bag is its log time, on) and, before the first, the vehicle file's mass and
    density. With a mass record the inertia scales with the mass (constant radii of gyration).
    ``geometry`` corrects for an IMU and an air-data sensor away from the centre of gravity
    (:func:`~aero_sysid.sampling.kinematics.specific_force_at_cg`,
    :func:`~aero_sysid.sampling.kinematics.air_velocity_at_cg`). Faults are counted
    in :attr:`counters` (reason → count; also 'accepted_<kind>', 'ignored_<kind>', 'samples',
    'resets') with the latest message per reason in :attr:`last_detail`, and the rejected
    messages per topic in :attr:`rejections` ((kind, reason) → count). :attr:`roll_gust`: whether
    each sample carries its roll-gust exposure (asked for, p̂ an input, coefficients computed).
    """

    def __init__(self, vehicle: Vehicle, config: SamplerConfig = SamplerConfig(),
                 geometry: SensorGeometry = SensorGeometry()) -> None:
        if config.needs_rates:
            raise ConfigError('sampler.window_s/gap_periods are set: resolve them from the '
                              'measured rates first (SamplerConfig.resolved)')
        self.vehicle = vehicle
        self.config = config
        self.geometry = geometry
        self.input_names: tuple[str, ...] = config.inputs
        self.coefficient_names: tuple[str, ...] = (
            config.coefficients if config.with_coefficients else ())
        self._counters: Counter[str] = Counter()
        self._details: dict[str, str] = {}
        self.counters: Mapping[str, int] = MappingProxyType(self._counters)
        self.last_detail: Mapping[str, str] = MappingProxyType(self._details)
        self._rejections: Counter[tuple[str, str]] = Counter()
        self.rejections: Mapping[tuple[str, str], int] = MappingProxyType(self._rejections)
        self._controls = config.control_names
        optional = _optional_streams(config)
        required = ['odom'] + (['controls'] if self._controls else [])
        self._kinds = set(used_kinds(config))
        self._held: dict[str, list[tuple[int, float]]] = {k: [] for k in HELD_KINDS}
        self._newest: Optional[int] = None     # newest stamp accepted since the last reset
        self._guard = StampGuard(int(round(config.max_future * NS_PER_S)))
        self._jumps = JumpDetector(int(round(config.jump_threshold * NS_PER_S)),
                                   int(round(config.max_gap * NS_PER_S)))
        self._aligner = StampAligner(required, optional, config.max_gap, config.max_wait,
                                     self._drop, config.interpolation,
                                     start_grace=config.max_gap if config.with_coefficients
                                     else None)
        self._deferred: Optional[list[AlignedState]] = None   # states add_many processes later
        self._differentiator: Optional[StreamingDifferentiator] = None
        if config.differentiates:
            self._differentiator = StreamingDifferentiator(
                config.window, config.order, config.differentiator,
                int(round(config.max_gap * NS_PER_S)), self._drop)
        self._gust = (GustRateFilter(vehicle.span, config.max_gap) if config.gust_inputs
                      else None)
        # The roll gust's exposure of offline training samples (gusts.roll_gust_exposure).
        self.roll_gust: bool = (config.roll_gust and 'p_hat' in config.inputs
                                and config.with_coefficients)

    @property
    def delay_samples(self) -> int:
        """Sample periods the differentiator holds a sample back (0: causal or none)."""
        return self._differentiator.lag if self._differentiator is not None else 0

    @property
    def delay(self) -> float:
        """Latency (s) the differentiator adds: delay_samples × the recent IMU sample period.

        0.0 when it adds none; NaN while the period is not yet known (fewer than two samples).
        """
        if self._differentiator is None or self.delay_samples == 0:
            return 0.0
        return self.delay_samples * self._differentiator.recent_period()

    def add(self, kind: str, msg: Any) -> list[Sample]:
        """Take one message of ``kind``; return the samples it completed (possibly none).

        A bad message is counted and dropped, never raised. Raises ValueError only for a
        ``kind`` that is not one of :data:`aero_sysid.messages.records.KINDS` (a programming
        error).
        """
        return self._take(kind, msg, parse)

    def add_serialised(self, kind: str, data: bytes) -> list[Sample]:
        """:meth:`add` for a message in its CDR bytes (a bag's, or a raw subscription's)."""
        return self._take(kind, data, parse_serialised)

    def add_many(self, messages: Iterable[tuple[str, Any]], *,
                 serialised: bool = False) -> list[Sample]:
        """:meth:`add` each ``(kind, message)`` in turn; return every sample they completed.

        The samples, counters and state afterwards are those of calling :meth:`add` (or
        :meth:`add_serialised`) once per message; the numerical work is done once over all the
        aligned states instead of once per message, which is what makes offline replay fast.
        """
        messages = list(messages)
        parsed = self._parse_many(messages) if serialised else [None] * len(messages)
        out: list[Sample] = []
        self._deferred = []
        try:
            for (kind, msg), record in zip(messages, parsed):
                out += self._take(kind, msg, parse, record)
            out += self._settle()
        finally:
            self._deferred = None
        return out

    def _parse_many(self, messages: Sequence[tuple[str, bytes]]
                    ) -> list[Optional['Record | InvalidMessage']]:
        """Each used message's record (or rejection), parsed kind by kind in bulk."""
        rows: dict[str, list[int]] = {}
        for i, (kind, _) in enumerate(messages):
            if kind in self._kinds:
                rows.setdefault(kind, []).append(i)
        out: list[Optional['Record | InvalidMessage']] = [None] * len(messages)
        for kind, index in rows.items():
            for i, record in zip(index, parse_serialised_many(
                    kind, [messages[i][1] for i in index], self._controls)):
                out[i] = record
        return out

    def _take(self, kind: str, msg: Any, read: Callable[..., Record],
              parsed: 'Record | InvalidMessage | None' = None) -> list[Sample]:
        if kind not in KINDS:
            raise ValueError(f'unknown message kind {kind!r} (expected one of {", ".join(KINDS)})')
        if kind not in self._kinds:
            self._counters[f'ignored_{kind}'] += 1
            return []
        try:
            if isinstance(parsed, InvalidMessage):
                raise parsed
            record = read(kind, msg, self._controls) if parsed is None else parsed
            if kind == 'imu' and self.config.with_coefficients:
                self._check_specific_force(record)
        except InvalidMessage as exc:
            self._reject(kind, exc)
            return []
        if kind == 'mass':
            if self._newest is None:
                self._drop('early_mass', 'mass: arrived before any stamped message; the vehicle '
                           'file mass applies until the next one')
                self._rejections[(kind, 'early_mass')] += 1
                return []
            return self._accept(record._replace(stamp_ns=self._newest))
        try:
            self._guard.check(kind, record.stamp_ns)
        except InvalidMessage as exc:
            if not self._jumps.offer(record, exc, self._guard.last(kind)):
                self._reject(kind, exc)
            out = self._restart() if self._jumps.confirmed else []
            self._count_strays()
            return out
        if kind == 'imu':   # the current timeline goes on: held records were strays
            self._jumps.release()
            self._count_strays()
        return self._accept(record)

    @property
    def kinds(self) -> frozenset[str]:
        """The message kinds this sampler uses (others are only counted as ignored)."""
        return frozenset(self._kinds)

    def last_stamp_ns(self, kind: str) -> Optional[int]:
        """The stamp (ns) of the latest message accepted on ``kind`` since the last reset."""
        return self._guard.last(kind)

    def flush(self) -> list[Sample]:
        """End of data: emit the samples still held for a centred window, then start afresh."""
        with np.errstate(all='ignore'):
            out = self._settle() + self._process(self._aligner.flush())
            held = self._differentiator.end_segment() if self._differentiator is not None else []
            out += self._samples(held)
        self._clear()
        return out

    def reset(self) -> None:
        """Drop every buffer and the alignment and stamp-order state (after a clock jump).

        Nothing held is emitted and no later sample's window reaches back across the reset.
        Counters are kept.
        """
        self._counters['resets'] += 1
        self._clear()

    def _clear(self) -> None:
        for history in self._held.values():
            history.clear()
        if self._gust is not None:
            self._gust.reset()
        self._newest = None
        self._jumps.release()
        self._count_strays()
        self._aligner.reset()
        self._guard.reset()
        if self._differentiator is not None:
            self._differentiator.reset()

    def _drop(self, reason: str, detail: str) -> None:
        self._counters[reason] += 1
        self._details[reason] = detail

    def _reject(self, kind: str, exc: InvalidMessage) -> None:
        """Count one rejected message of ``kind``."""
        self._drop(exc.reason, f'{kind}: {exc.detail}')
        self._rejections[(kind, exc.reason)] += 1

    def _count_strays(self) -> None:
        for record, exc in self._jumps.strays():
            self._reject(record.kind, exc)

    def _check_specific_force(self, record: Record) -> None:
        magnitude = float(np.linalg.norm(record.values[3:6]))
        if magnitude > self.config.max_specific_force:
            raise InvalidMessage('specific_force_limit', f'|linear_acceleration| '
                                 f'{magnitude:.1f} m/s² > {self.config.max_specific_force:g}')

    def _accept(self, record: Record) -> list[Sample]:
        self._counters[_ACCEPTED[record.kind]] += 1
        if record.kind in HELD_KINDS:
            history = self._held[record.kind]
            if record.kind != 'mass' or not history or history[-1][0] < record.stamp_ns:
                history.append((record.stamp_ns, float(record.values[0])))
            else:     # two mass messages between stamped ones: the later one applies
                history[-1] = (record.stamp_ns, float(record.values[0]))
            if record.kind != 'mass':
                self._guard.accept(record.kind, record.stamp_ns)
            return []
        self._guard.accept(record.kind, record.stamp_ns)
        self._newest = (record.stamp_ns if self._newest is None
                        else max(self._newest, record.stamp_ns))
        states = self._aligner.add(record)
        if not states:
            return []
        if self._deferred is not None:
            self._deferred += states
            return []
        with np.errstate(all='ignore'):  # overflow from absurd values: caught as non-finite
            return self._process(states)

    def _settle(self) -> list[Sample]:
        """Process the aligned states :meth:`add_many` has deferred (before any reset)."""
        if not self._deferred:
            return []
        states, self._deferred = self._deferred, []
        with np.errstate(all='ignore'):
            return self._process(states)

    def _restart(self) -> list[Sample]:
        """The clock jumped: reset, then take the held records of the new timeline."""
        records = self._jumps.take()
        old = self._guard.last('imu')
        new = next(r.stamp_ns for r in records if r.kind == 'imu')
        since = 'the start' if old is None else f'{old / NS_PER_S:.3f} s'
        out = self._settle()
        self._drop('time_jump', f'imu stamps jumped from {since} to {new / NS_PER_S:.3f} s: '
                   'sampler reset')
        self._rejections[('imu', 'time_jump')] += 1
        self.reset()
        for record in records:
            try:
                self._guard.check(record.kind, record.stamp_ns)
            except InvalidMessage as exc:
                self._reject(record.kind, exc)
                continue
            out += self._accept(record)
        return out

    def _process(self, states: list[AlignedState]) -> list[Sample]:
        ready: list[tuple[tuple[AlignedState, _AirData], Optional[np.ndarray]]] = []
        for state, air in zip(states, self._air_data(states)):
            reason = self._limit(air)
            if reason is not None:
                self._drop(reason[0], f'sample at {state.stamp_ns / NS_PER_S:.6f} s: {reason[1]}')
                if self._differentiator is not None:  # no window spans an invalid stretch
                    ready += self._differentiator.end_segment()
                continue
            if self._differentiator is None:
                ready.append(((state, air), None))
            else:
                signals = np.append(state.values['imu'][:3], air.alpha)  # p, q, r, α
                ready += self._differentiator.push(state.stamp_ns, signals, (state, air))
        return self._samples(ready)

    def _air_data(self, states: Sequence[AlignedState]) -> list[_AirData]:
        """Air data of each state, computed over all of them at once."""
        if not states:
            return []
        odom = np.array([s.values['odom'] for s in states])                      # (M, 4)
        measured = np.array(['air_velocity' in s.values for s in states])
        velocity = np.array([s.values['air_velocity'] if 'air_velocity' in s.values
                             else s.values['odom'][1:4] for s in states])        # (M, 3)
        if measured.any() and not self.geometry.is_identity:
            rates = np.array([s.values['imu'][:3] for s in states])
            velocity[measured] = kinematics.air_velocity_at_cg(
                velocity[measured], rates[measured], np.array(self.geometry.air_data_frd),
                self.geometry.upwash)
        winds: list[Optional[tuple[float, float, float]]] = [None] * len(states)
        if self._gust is not None or self.roll_gust:
            wind = np.full((len(states), 3), np.nan)
            wind[measured] = odom[measured, 1:4] - velocity[measured]
            winds = [tuple(w) for w in wind.tolist()]
        airspeed, alpha, beta = kinematics.air_data(velocity)
        density = np.broadcast_to(self.vehicle.density(odom[:, 0]), airspeed.shape)
        flags = np.where(measured, FLAG_AIR_VELOCITY, 0)
        if self.vehicle.air_density == 0.0 and self._held['static_pressure'] \
                and self._held['static_temperature']:
            stamps = np.array([s.stamp_ns for s in states])
            rho = density_from_air_data(self._held_at('static_pressure', stamps),
                                        self._held_at('static_temperature', stamps))
            have = np.isfinite(rho)
            density = np.where(have, rho, density)
            flags = flags | np.where(have, FLAG_AIR_DATA, 0)
        qbar = kinematics.dynamic_pressure(density, airspeed)
        return [_AirData(*a) for a in zip(airspeed.tolist(), alpha.tolist(), beta.tolist(),
                                          qbar.tolist(), flags.tolist(), winds)]

    def _held_at(self, kind: str, stamps_ns: np.ndarray) -> np.ndarray:
        """The held stream's latest value at or before each stamp (NaN before its first)."""
        history = self._held[kind]
        at = np.array([t for t, _ in history])
        values = np.append(np.array([v for _, v in history]), np.nan)
        index = np.searchsorted(at, stamps_ns, side='right') - 1
        return values[np.where(index >= 0, index, -1)]

    def _prune_held(self, before_ns: int) -> None:
        """Forget held records no sample at or after ``before_ns`` can use."""
        for history in self._held.values():
            keep = bisect_right([t for t, _ in history], before_ns) - 1
            if keep > 0:
                del history[:keep]

    def _limit(self, air: _AirData) -> Optional[tuple[str, str]]:
        c = self.config
        if not air.airspeed >= c.min_airspeed:
            return 'low_airspeed', f'airspeed {air.airspeed:.2f} m/s < {c.min_airspeed:g} m/s'
        if abs(air.alpha) > c.max_alpha:
            return 'alpha_limit', (f'|alpha| {math.degrees(abs(air.alpha)):.1f} deg > '
                                   f'{math.degrees(c.max_alpha):.1f} deg')
        if abs(air.beta) > c.max_beta:
            return 'beta_limit', (f'|beta| {math.degrees(abs(air.beta)):.1f} deg > '
                                  f'{math.degrees(c.max_beta):.1f} deg')
        if not air.dynamic_pressure >= c.min_dynamic_pressure:
            return 'low_dynamic_pressure', (f'dynamic pressure {air.dynamic_pressure:.1f} Pa < '
                                            f'{c.min_dynamic_pressure:g} Pa')
        return None

    def _samples(self, ready: Sequence[tuple[tuple[AlignedState, _AirData],
                                             Optional[np.ndarray]]]) -> list[Sample]:
        if not ready:
            return []
        states = [state for (state, _), _ in ready]
        air = [a for (_, a), _ in ready]
        imu = np.array([s.values['imu'] for s in states])                   # (M, 6)
        rates, specific_force = imu[:, :3], imu[:, 3:]
        derivatives = (None if ready[0][1] is None                   # (M, 4 or 6) or None
                       else np.array([d for _, d in ready if d is not None]))
        airspeed = np.array([a.airspeed for a in air])
        alpha = np.array([a.alpha for a in air])
        flags = np.array([a.flags for a in air])
        stamps = np.array([s.stamp_ns for s in states])
        mass = None
        if self._held['mass']:
            mass = self._held_at('mass', stamps)
            flags |= np.where(np.isfinite(mass), FLAG_MASS, 0)
            mass = np.where(np.isfinite(mass), mass, self.vehicle.mass)
        self._prune_held(int(stamps[-1]))
        controls = np.array([s.values['controls'] for s in states]) if self._controls else None
        settling = np.zeros(len(states), dtype=bool)   # gust lags restarted, not settled
        gust = None
        if self._gust is not None:
            wind = np.array([a.wind for a in air], dtype=float)
            gust = self._gust.filter(stamps, airspeed, wind, rates)
            settling = np.isnan(gust).any(axis=1) & np.isfinite(wind).all(axis=1)
        inputs = kinematics.model_inputs(
            self.input_names, self.vehicle, airspeed=airspeed, alpha=alpha,
            beta=np.array([a.beta for a in air]), rates=rates,
            alpha_dot=None if derivatives is None else derivatives[:, 3], gust_rates=gust,
            controls={n: controls[:, i] for i, n in enumerate(self._controls)}
            if controls is not None else None)
        coefficients = None
        if self.config.with_coefficients:
            assert derivatives is not None
            thrust = np.zeros((len(states), 6))
            for i, s in enumerate(states):
                if 'thrust' in s.values:
                    thrust[i] = s.values['thrust']
                    flags[i] |= FLAG_THRUST
            if any(self.geometry.imu_position):
                specific_force = kinematics.specific_force_at_cg(
                    specific_force, rates, derivatives[:, :3], np.array(self.geometry.imu_frd))
            force, moment = kinematics.aerodynamic_force_moment(
                self.vehicle, specific_force=specific_force, rates=rates,
                rates_dot=derivatives[:, :3], thrust=thrust, mass=mass)
            coefficients = kinematics.coefficients(
                self.coefficient_names, self.vehicle, force=force, moment=moment, alpha=alpha,
                dynamic_pressure=np.array([a.dynamic_pressure for a in air]))
        exposure = (roll_gust_exposure(
            np.array([a.wind for a in air], dtype=float)[:, 2], airspeed,
            np.array([a.dynamic_pressure for a in air]),
            np.array([s.values['odom'][0] for s in states]), self.vehicle)
            if self.roll_gust else None)
        finite = np.isfinite(inputs).all(axis=1)
        if coefficients is not None:
            finite &= np.isfinite(coefficients).all(axis=1)
        out = []
        for i, state in enumerate(states):
            if settling[i]:
                self._drop('gust_settling', f'sample at {state.stamp_ns / NS_PER_S:.6f} s: the '
                           'rotational-gust lags are settling after a restart')
                continue
            if not finite[i]:
                self._drop('nan', f'sample at {state.stamp_ns / NS_PER_S:.6f} s: non-finite '
                           'input or coefficient')
                continue
            out.append(Sample(state.stamp_ns / NS_PER_S, inputs[i],
                              None if coefficients is None else coefficients[i], state.stamp_ns,
                              int(flags[i]), None if exposure is None else exposure[i]))
        self._counters['samples'] += len(out)
        return out


def bag_samples(path: 'str | Path', sampler: CoefficientSampler,
                messages: Iterator[tuple[str, int, bytes]],
                kind_of: Mapping[str, str]) -> Iterator[list[Sample]]:
    """The samples of a bag's serialised ``messages`` (topic, log time, CDR), chunk by chunk.

    ``kind_of`` maps each topic to its kind. A message that cannot be decoded at all means the
    bag is damaged, as it would be if deserialising it failed: BagError naming ``path``.
    """
    while chunk := list(itertools.islice(messages, CHUNK)):
        samples = sampler.add_many([(kind_of[t], data) for t, _, data in chunk],
                                   serialised=True)
        if sampler.counters.get('malformed'):
            raise BagError(f'{path}: bag is truncated or corrupt (a message cannot be '
                           f'decoded: {sampler.last_detail["malformed"]})')
        yield samples


def sample_bag(path: 'str | Path', vehicle: Vehicle, config: SamplerConfig = SamplerConfig(),
               topics: Optional[Mapping[str, str]] = None, *,
               names: TopicNames = TopicNames(),
               counters: Optional[dict[str, int]] = None,
               geometry: SensorGeometry = SensorGeometry()) -> SampleSet:
    """Sample a recorded bag offline: every message through a :class:`CoefficientSampler`.

    The messages are read as their CDR bytes and sampled in chunks
    (:meth:`CoefficientSampler.add_many`: the samples of adding them one by one).

    ``topics`` maps a kind ('imu', 'odom', 'controls', 'air_velocity', 'thrust') to its topic
    name (default: the kind), which ``names`` resolves as a node would (namespace, remaps) to
    the bag's topic (:mod:`~aero_sysid.messages.topics`: ``/imu`` and ``imu`` in a bag are the
    same). The imu and odom topics, and controls when the inputs name a control, must be in the
    bag, and every topic read must have its kind's type. Unless ``config`` says otherwise, the
    optional air_velocity and thrust topics are used exactly when the bag has them; topics the
    sampler does not use are not read. ``counters``, when
    given, receives the sampler's counters. A ``config`` with ``window_s``/``gap_periods`` is
    resolved from the bag's measured rates (:func:`~aero_sysid.sampling.rates.stream_periods`);
    ``geometry`` places the sensors (:class:`CoefficientSampler`); the mass and static air-data
    topics are used when the bag has them. Returns the samples in stamp order
    (``coefficient_names`` is empty when ``config.with_coefficients`` is False).

    Raises:
        ConfigError: ``topics`` names an unknown kind.
        BagError: the bag cannot be read, lacks a required topic (air_velocity too for the
            rotational-gust inputs), or yields no sample.
    """
    wanted = dict(DEFAULT_TOPICS)
    for kind, topic in (topics or {}).items():
        if kind not in wanted:
            raise ConfigError(f'topics: unknown kind {kind!r} '
                              f'(expected one of {", ".join(KINDS)})')
        wanted[kind] = topic
    present = bag_topics(path)
    if config.use_air_velocity is None:
        air = find_topic(path, names.resolve(wanted['air_velocity']), present) is not None
        if config.gust_inputs and not air:
            raise BagError(f'{path}: no {names.resolve(wanted["air_velocity"])} topic, and the '
                           f'inputs {", ".join(config.gust_inputs)} need the wind it measures')
        config = replace(config, use_air_velocity=air)
    if config.use_thrust is None:
        config = replace(config, use_thrust=find_topic(
            path, names.resolve(wanted['thrust']), present) is not None)
    require = ['imu', 'odom'] + (['controls'] if config.control_names else [])
    require += ['air_velocity'] if config.needs_air_velocity else []
    require += ['thrust'] if config.use_thrust and config.with_coefficients else []
    kind_of = state_topics(path, present, names,
                           {k: wanted[k] for k in KINDS if k in used_kinds(config)}, require)
    if config.needs_rates:
        config = config.resolved(stream_periods(path, kind_of))
    sampler = CoefficientSampler(vehicle, config, geometry)
    samples: list[Sample] = []
    messages = read_messages(path, topics=list(kind_of), serialised=True)
    for chunk in bag_samples(path, sampler, messages, kind_of):
        samples += chunk
    samples += sampler.flush()
    if counters is not None:
        counters.update(sampler.counters)
    if not samples:
        drops = ', '.join(f'{k}: {n}' for k, n in sorted(sampler.counters.items(),
                                                          key=lambda item: -item[1])
                          if not k.startswith(('accepted_', 'ignored_')))
        raise BagError(f'{path}: no valid samples ({drops or "no messages"})')
    n_out = len(sampler.coefficient_names)
    out = SampleSet(
        stamps=np.array([s.stamp for s in samples]),
        inputs=np.stack([s.inputs for s in samples]),
        coefficients=(np.stack([s.coefficients for s in samples if s.coefficients is not None])
                      if n_out
                      else np.zeros((len(samples), 0))),
        input_names=sampler.input_names, coefficient_names=sampler.coefficient_names,
        flags=np.array([s.flags for s in samples]),
        roll_gust=(np.stack([s.roll_gust for s in samples if s.roll_gust is not None])
                   if sampler.roll_gust else None))
    return smooth_samples(out, config.smoothing_s, config.max_gap)


def smooth_samples(samples: SampleSet, span: float, max_gap: float) -> SampleSet:
    """``samples`` with inputs and coefficients smoothed over ``span`` s (0: unchanged).

    Per run of samples whose stamps are at most ``max_gap`` s apart; the window is the odd
    number of samples spanning ``span`` at the samples' median period (at least
    ``SMOOTHING_ORDER + 2``). Runs shorter than the window are left as they are.

    The inputs' noise variance is measured before smoothing (unless already set) and kept,
    scaled by the smoother's variance gain, as ``input_noise``, with its growth with the lag
    as ``noise_growth``: after smoothing the noise is no longer white at the sample rate, so
    neither can be measured from the smoothed inputs.
    """
    if span <= 0.0 or len(samples) < 2:
        return samples
    steps = np.diff(samples.stamps)
    window = odd_window(span, float(np.median(steps)), SMOOTHING_ORDER)
    data = np.concatenate([samples.inputs, samples.coefficients], axis=1)
    bounds = np.concatenate([[0], np.flatnonzero(steps > max_gap) + 1, [len(samples)]])
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        data[lo:hi] = smooth(samples.stamps[lo:hi], data[lo:hi], window, SMOOTHING_ORDER)
    n_in = samples.inputs.shape[1]
    noise = samples.noise_variance() * smoothing_gain(window, SMOOTHING_ORDER) ** 2
    return replace(samples, inputs=data[:, :n_in], coefficients=data[:, n_in:],
                   input_noise=noise, noise_growth=samples.input_noise_growth())
