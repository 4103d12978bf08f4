"""``aero-sysid inspect BAG --vehicle FILE [--out DIR]``: a flight's data quality, before fitting.

Before fitting: per state topic the message count, rate, stamp jitter, gaps and time span (from
the header stamps; the mass topic, which has none, from its log times); then the samples as
``fit`` computes them (the same offline settings and time windows) and the excitation of each
model input: spread, range, frequency band, variance inflation, the correlation between inputs,
the condition number of the regressors and which inputs' derivatives the flight can separate
(:mod:`aero_sysid.sampling.quality`). With an ``air_velocity`` topic, also how large the air's
own rotation is beside the body rates the inputs hold
(:func:`~aero_sysid.commands.samples.gust_rotation`) and, with p̂
among the inputs, how much of the p̂ slopes the roll gust it predicts would hide
(:func:`~aero_sysid.identification.roll_gust.roll_gust_bias`). With ``--out
DIR``: ``DIR/quality.json`` (the same numbers) and ``DIR/states.png`` (the inputs and
coefficients against time), written atomically.
"""

import argparse
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from aero_sysid.atomic_file import atomic_write_bytes, atomic_write_text
from aero_sysid.commands.samples import (
    add_sampling_arguments,
    counters_text,
    gust_rotation,
    gust_rotation_text,
    measured_note,
    measured_samples,
    offline_settings,
    propulsion_note,
)
from aero_sysid.errors import ConfigError
from aero_sysid.identification.roll_gust import roll_gust_bias
from aero_sysid.messages.bagio import bag_topics
from aero_sysid.messages.records import KINDS, NS_PER_S
from aero_sysid.messages.topics import state_topics, topic_names
from aero_sysid.sampling.quality import (
    bag_span,
    Excitation,
    excitation,
    stream_quality,
)
from aero_sysid.sampling.rates import topic_stamps
from aero_sysid.sampling.samples import SampleSet


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid inspect``."""
    parser.add_argument('bag', type=Path, metavar='BAG', help='rosbag2 directory')
    parser.add_argument('--out', type=Path, metavar='DIR',
                        help='folder for quality.json and states.png (created if missing)')
    add_sampling_arguments(parser)


def _finite(value: float) -> Any:
    return float(value) if math.isfinite(value) else None


def _excitation_json(e: Excitation) -> dict[str, Any]:
    return {
        'inputs': {name: {'spread': _finite(e.spread[j]), 'min': _finite(e.minimum[j]),
                          'max': _finite(e.maximum[j]),
                          'band_hz': [_finite(v) for v in e.band[j]],
                          'vif': _finite(e.vif[j]), 'determinable': bool(e.determinable[j])}
                   for j, name in enumerate(e.names)},
        'correlation': [[_finite(v) for v in row] for row in e.correlation],
        'condition_number': _finite(e.condition)}


def _figure(samples: SampleSet, start_ns: int, path: Path) -> None:
    """The inputs and coefficients against time (s from the bag start), one panel each."""
    from matplotlib.figure import Figure  # only here: the report itself needs no matplotlib
    names = list(samples.input_names) + list(samples.coefficient_names)
    values = np.column_stack([samples.inputs, samples.coefficients])
    t = np.asarray(samples.stamps) - start_ns / NS_PER_S
    fig = Figure(figsize=(9.0, 1.6 * len(names)))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name, column in zip(axes, names, values.T):
        ax.plot(t, column, '.', markersize=1.0)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time from the bag start (s)')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png', dpi=90)
    atomic_write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    """Print the report (and write it with the figure under ``--out``); returns 0."""
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ConfigError(f'{args.out}: exists and is not a folder')
    settings = offline_settings(args.vehicle)
    names = topic_names(args)
    start_ns, end_ns = bag_span(args.bag)
    present = bag_topics(args.bag)
    kind_of = state_topics(args.bag, present, names, {k: k for k in KINDS}, ('imu', 'odom'))
    print(f'aero-sysid inspect: {args.bag}: {(end_ns - start_ns) / NS_PER_S:.3f} s from '
          f'{start_ns / NS_PER_S:.3f} to {end_ns / NS_PER_S:.3f} s (log time)')
    streams = {}
    for topic, (stamps, _) in sorted(topic_stamps(args.bag, kind_of).items()):
        q = stream_quality(stamps, start_ns)
        streams[topic] = {'kind': kind_of[topic], **{k: (_finite(v) if isinstance(v, float)
                                                         else v) for k, v in vars(q).items()}}
        print(f'  {topic:<22} {q.count:8d} msgs {q.rate:9.3f} Hz  jitter {q.jitter * 1e6:9.1f} '
              f'us  max step {q.max_step:8.4f} s  gaps {q.gaps:5d}  backward {q.backward:3d}  '
              f'{q.start:9.3f} to {q.end:9.3f} s')
    print(f'aero-sysid inspect: sampler settings: {settings.describe()}')
    counters: dict[str, int] = {}
    samples = measured_samples(args.bag, settings, args, names=names, counters=counters)
    e = excitation(samples)
    print(f'aero-sysid inspect: {len(samples)} samples; {propulsion_note(samples)}; '
          f'{measured_note(samples)}; rejected: {counters_text(counters)}')
    print(f'  {"input":<14} {"spread":>10} {"min":>10} {"max":>10} {"band (Hz)":>17} '
          f'{"VIF":>8}  derivatives')
    for j, name in enumerate(e.names):
        band = f'{e.band[j][0]:.3f}-{e.band[j][1]:.3f}'
        verdict = 'determinable' if e.determinable[j] else (
            'NOT excited' if not e.spread[j] > 0 or not math.isfinite(e.vif[j])
            else 'confounded with other inputs')
        print(f'  {name:<14} {e.spread[j]:10.4g} {e.minimum[j]:10.4g} {e.maximum[j]:10.4g} '
              f'{band:>17} {e.vif[j]:8.3g}  {verdict}')
    print(f'  condition number of the standardised regressors: {e.condition:.3g}')
    pairs = [(abs(e.correlation[i, j]), e.names[i], e.names[j])
             for i in range(len(e.names)) for j in range(i + 1, len(e.names))
             if math.isfinite(e.correlation[i, j])]
    for r, a, b in sorted(pairs, reverse=True)[:3]:
        print(f'  |correlation| {a}/{b}: {r:.3f}')
    gusts, why = ({}, 'no air_velocity topic') if 'air_velocity' not in kind_of.values() \
        else gust_rotation(args.bag, settings, args, names)
    if gusts:
        print(f'aero-sysid inspect: {gust_rotation_text(gusts)}; in turbulence list them beside '
              'the rates in sampler.inputs (docs/interface.md)')
    elif 'air_velocity' in kind_of.values():
        print(f"aero-sysid inspect: the air's own rotation: {why}")
    try:
        gust = roll_gust_bias(samples)
    except ValueError as exc:        # least squares cannot fit these samples: nothing to say
        gust = None
        print(f'aero-sysid inspect: no roll-gust prediction ({exc})')
    share, sigma_w = (0.0, 0.0) if gust is None else (gust.share, gust.vertical_gust_std)
    if gust is not None and gust.share > 0.0:
        print(f'aero-sysid inspect: {gust.note()}')
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        report = {'bag': str(args.bag), 'span_s': [start_ns / NS_PER_S, end_ns / NS_PER_S],
                  'topics': streams, 'samples': len(samples), 'rejected': counters,
                  'sampler': settings.describe(), 'excitation': _excitation_json(e),
                  'gust_rotation': {g: _finite(v) for g, v in gusts.items()},
                  'gust_rotation_note': why, 'roll_gust_share': share,
                  'vertical_gust_std': sigma_w}
        atomic_write_text(args.out / 'quality.json', json.dumps(report, indent=1) + '\n')
        _figure(samples, start_ns, args.out / 'states.png')
        print(f'aero-sysid inspect: wrote {args.out / "quality.json"} and '
              f'{args.out / "states.png"}')
    return 0
