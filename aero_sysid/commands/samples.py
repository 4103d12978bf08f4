"""``aero-sysid samples BAG --vehicle FILE --out FILE.csv``: the measured samples of a flight.

Samples the bag as ``fit`` does (the offline settings below) and writes one CSV row per valid
sample: its stamp (s) and time from the bag's start (s), the model inputs, the measured
coefficients and the flags saying what was measured (air_velocity, thrust, mass, air_data: 1)
rather than taken from the vehicle file or assumed. The rejection counters are printed.

Offline settings (also ``fit`` and ``inspect``): the parameter file's ``sampler`` node section,
with what it leaves unset taken from :data:`~aero_sysid.sampling.sampler.OFFLINE_DEFAULTS`
(the centred differentiator over 0.08 s, a largest gap of 2.5 periods of the slowest aligned
stream, both resolved from the bag's measured rates, and inputs and coefficients smoothed over
0.2 s), and the sensor positions of the vehicle
block (``vehicle.imu_position``, ``vehicle.air_data_position``, ``vehicle.upwash``).
"""

import argparse
from dataclasses import dataclass, replace
import io
from pathlib import Path
from typing import Any, Optional

import numpy as np

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.errors import BagError, ConfigError
from aero_sysid.messages.topics import add_topic_arguments, topic_names, TopicNames
from aero_sysid.parameters import (
    geometry_from,
    GEOMETRY_SPECS,
    node_values,
    sampler_config_from,
    TRAINING_SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.quality import bag_span, MIN_SPREAD, select_segments, time_windows
from aero_sysid.sampling.sampler import offline_config, sample_bag, SamplerConfig
from aero_sysid.sampling.samples import FLAG_NAMES, GUST_OF, SampleSet
from aero_sysid.sampling.vehicle import SensorGeometry, Vehicle

NODE_NAME = 'sampler'    # the section the offline commands read, as the live sampler node does
# Spread of a gust input over its rate's, measured on JSBSim's development aircraft (100 s
# cards, realistic sensor noise, the training flights): calm air 0.13-0.32 (the wind sensors'
# noise, lagged), moderate turbulence 0.99-2.20. Printed with the figures, so a reader can
# place a flight; above GUST_HINT (between the two) fit suggests listing the gust inputs.
GUST_SCALE_NOTE = ("JSBSim: calm air 0.13-0.32, the wind sensors' noise; "
                   'moderate turbulence 0.99-2.20')
GUST_HINT = 0.75
@dataclass(frozen=True)
class OfflineSettings:
    """What an offline command samples with: vehicle, sampler settings, sensor geometry."""

    vehicle: Vehicle
    sampler: SamplerConfig
    geometry: SensorGeometry

    def describe(self) -> str:
        """One line of the sampler settings used (before resolution from the rates)."""
        c = self.sampler
        window = (f'window {c.window_s:g} s (from the IMU rate)' if c.window_s > 0
                  else f'window {c.window} samples')
        gap = (f'max_gap {c.gap_periods:g} periods of the slowest stream' if c.gap_periods > 0
               else f'max_gap {c.max_gap:g} s')
        g = self.geometry
        smoothing = (f'inputs and coefficients smoothed over {c.smoothing_s:g} s'
                     if c.smoothing_s > 0 else 'no smoothing')
        return (f'{c.differentiator} differentiator, {window}, order {c.order}, {gap}, '
                f'{c.interpolation} interpolation, {smoothing}; IMU at {list(g.imu_position)} m, '
                f'air data at {list(g.air_data_position)} m (base_link, from the CG), '
                f'upwash {g.upwash:g}')


def offline_settings(path: Path) -> OfflineSettings:
    """The offline settings of a parameter file (module docstring)."""
    values = node_values(path, NODE_NAME, VEHICLE_SPECS + TRAINING_SAMPLER_SPECS)
    given = node_values(path, NODE_NAME, [replace(s, default=None)
                                          for s in TRAINING_SAMPLER_SPECS])
    explicit = {k.removeprefix('sampler.') for k in given}
    try:
        return OfflineSettings(vehicle_from(values),
                               offline_config(sampler_config_from(values), explicit),
                               geometry_from(node_values(path, NODE_NAME, GEOMETRY_SPECS)))
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None


def add_window_arguments(parser: argparse.ArgumentParser) -> None:
    """``--start``, ``--end`` and ``--segment`` (seconds from the bag's start)."""
    window = parser.add_argument_group(
        'time windows (s from the bag start, i.e. its first message; default: the whole bag)')
    window.add_argument('--start', type=float, metavar='S',
                        help='first time used, s from the bag start')
    window.add_argument('--end', type=float, metavar='S', help='last time used, s from the bag '
                        'start')
    window.add_argument('--segment', action='append', default=[], metavar='START:END',
                        help='a window, s from the bag start (repeatable: test points); the '
                        'samples of every window (and of --start/--end) are used')


def add_sampling_arguments(parser: argparse.ArgumentParser) -> None:
    """``--vehicle``, the time windows and the topic options of ``samples`` and ``inspect``."""
    parser.add_argument('--vehicle', type=Path, required=True,
                        help='ROS 2 parameter file (vehicle block, sampler section)')
    add_window_arguments(parser)
    add_topic_arguments(parser)


def measured_samples(bag: Path, settings: OfflineSettings, args: argparse.Namespace, *,
                     names: TopicNames = TopicNames(),
                     counters: Optional[dict[str, int]] = None) -> SampleSet:
    """The bag's samples within the windows of ``args`` (differentiated over the whole bag)."""
    windows = time_windows(args.start, args.end, args.segment)
    samples = sample_bag(bag, settings.vehicle, settings.sampler, names=names,
                         counters=counters, geometry=settings.geometry)
    return select_segments(samples, windows, bag_span(bag), bag)


def gust_rotation(bag: Path, settings: OfflineSettings, args: argparse.Namespace,
                  names: TopicNames) -> tuple[dict[str, float], str]:
    """Spread of each rate input's rotational-gust input over the rate's, and why there is none.

    For the inputs among ``settings``' that have one
    (:data:`~aero_sysid.sampling.samples.GUST_OF`), whose gust input is not
    already listed and that are excited (spread above
    :data:`~aero_sysid.sampling.quality.MIN_SPREAD`): the bag is sampled once more with the
    gust inputs added (they need its ``air_velocity`` topic), and both spreads come from those
    samples. Large figures mean the damping terms see rates no gyro measures. Returns the
    figures (gust input → ratio) and, when there are none, the reason ('' with figures).
    """
    if settings.sampler.use_air_velocity is False:
        return {}, 'the file ignores air_velocity (sampler.air_velocity)'
    inputs = settings.sampler.inputs
    rates = [n for n in inputs if n in GUST_OF and GUST_OF[n] not in inputs]
    if not rates:
        return {}, 'no q_hat or r_hat input without its gust input'
    sampler = replace(settings.sampler, inputs=tuple(rates) + tuple(GUST_OF[n] for n in rates))
    try:
        s = measured_samples(bag, replace(settings, sampler=sampler), args, names=names)
    except BagError as exc:
        return {}, f'not measured ({exc})'
    spread = s.inputs.std(axis=0)
    out = {GUST_OF[n]: float(spread[len(rates) + i] / spread[i])
           for i, n in enumerate(rates) if spread[i] > MIN_SPREAD}
    return out, '' if out else 'q_hat and r_hat are not excited'


def gust_rotation_text(figures: dict[str, float]) -> str:
    """The figures of :func:`gust_rotation` as the offline commands print them."""
    listed = ', '.join(f'{g} {v:.2f}x' for g, v in figures.items())
    return (f"the air's own rotation from the measured wind, spread over the rate's: {listed} "
            f'({GUST_SCALE_NOTE})')


def propulsion_note(samples: SampleSet) -> str:
    """Whether the coefficients are aerodynamic only or include propulsion (no thrust topic)."""
    flags = samples.flags if samples.flags is not None else np.zeros(len(samples), dtype=int)
    subtracted = int(np.count_nonzero(flags & FLAG_NAMES['thrust']))
    if subtracted == len(samples):
        return 'coefficients are aerodynamic (thrust topic subtracted)'
    if subtracted == 0:
        return 'coefficients INCLUDE PROPULSION (no thrust topic: net force and moment)'
    return (f'coefficients include propulsion for {len(samples) - subtracted} of '
            f'{len(samples)} samples (no thrust message there)')


def measured_note(samples: SampleSet) -> str:
    """How many samples had measured mass and air data."""
    flags = samples.flags if samples.flags is not None else np.zeros(len(samples), dtype=int)
    n = len(samples)
    mass = int(np.count_nonzero(flags & FLAG_NAMES['mass']))
    air = int(np.count_nonzero(flags & FLAG_NAMES['air_data']))
    return (f'mass from the mass topic for {mass}/{n} samples'
            f'{"" if mass else " (no mass topic: the vehicle file mass)"}; density from static '
            f'pressure and temperature for {air}/{n}{"" if air else " (ISA or the file)"}')


def counters_text(counters: dict[str, int]) -> str:
    """The rejection counters, largest first (accepted/ignored messages left out)."""
    drops = sorted(((k, n) for k, n in counters.items()
                    if n and not k.startswith(('accepted_', 'ignored_')) and k != 'samples'),
                   key=lambda item: (-item[1], item[0]))
    return ', '.join(f'{k} {n}' for k, n in drops) or 'none'


def samples_csv(samples: SampleSet, bag_start_ns: int) -> str:
    """The CSV text of the samples (header row, then one row per sample)."""
    flags = samples.flags if samples.flags is not None else np.zeros(len(samples), dtype=int)
    header = (['stamp', 'time'] + list(samples.input_names) + list(samples.coefficient_names)
              + list(FLAG_NAMES))
    columns: list[Any] = [np.asarray(samples.stamps),
                          np.asarray(samples.stamps) - bag_start_ns / 1e9]
    out = io.StringIO()
    out.write(','.join(header) + '\n')
    bits = np.stack([(flags & bit) > 0 for bit in FLAG_NAMES.values()], axis=-1).astype(int)
    for i in range(len(samples)):
        row = [f'{columns[0][i]:.9f}', f'{columns[1][i]:.6f}']
        row += [f'{v:.9g}' for v in samples.inputs[i]]
        row += [f'{v:.9g}' for v in samples.coefficients[i]]
        row += [str(b) for b in bits[i]]
        out.write(','.join(row) + '\n')
    return out.getvalue()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid samples``."""
    parser.add_argument('bag', type=Path, metavar='BAG', help='rosbag2 directory')
    parser.add_argument('--out', type=Path, required=True, help='output CSV file')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing file')
    add_sampling_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Write the samples CSV; returns 0."""
    if args.out.exists() and not args.overwrite:
        raise ConfigError(f'{args.out}: output exists (use --overwrite to replace it)')
    if not args.out.parent.is_dir():
        raise ConfigError(f'{args.out}: folder {args.out.parent} does not exist')
    settings = offline_settings(args.vehicle)
    print(f'aero-sysid samples: sampler settings: {settings.describe()}')
    counters: dict[str, int] = {}
    samples = measured_samples(args.bag, settings, args, names=topic_names(args),
                               counters=counters)
    atomic_write_text(args.out, samples_csv(samples, bag_span(args.bag)[0]))
    print(f'aero-sysid samples: {len(samples)} samples; {propulsion_note(samples)}; '
          f'{measured_note(samples)}')
    print(f'aero-sysid samples: rejected: {counters_text(counters)}; wrote {args.out}')
    return 0
