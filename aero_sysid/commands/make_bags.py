"""``aero-sysid make-bags``: regenerate the shipped bags, and their MANIFEST.json.

Every flight in :data:`aero_sysid.sim.scenarios.SCENARIOS` is simulated and written as a
zstd-compressed mcap rosbag2 ``DIR/<name>/``; ``DIR/MANIFEST.json`` records each file's sha256
(the integrity check of those files), each flight's one-line description and duration, the
vehicle constants and the versions that produced the bytes. The bytes are reproducible only on
the same CPU: numpy's and libm's kernels differ per CPU in the last bit, and the simulation
carries those bits into every float it writes. What every machine reproduces is the decoded
content: the same topics, message counts, stamps and labels exactly, and every float within
:data:`BAG_RTOL` of its field's scale (:func:`bag_differences`; ``--compare DIR`` checks the
regenerated bags against those in DIR). With ``--only`` the named bags are rewritten and
their manifest entries updated in place.
"""

import argparse
from dataclasses import fields, is_dataclass
import hashlib
from importlib.metadata import version
import json
import os
from pathlib import Path
import platform
import sys
from typing import Any

import numpy as np

import aero_sysid
from aero_sysid.errors import BagError, ConfigError
from aero_sysid.messages.bagio import read_messages
from aero_sysid.parameters import load_vehicle
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.scenarios import scenario, SCENARIOS

MANIFEST = 'MANIFEST.json'
# Float fields of a regenerated bag agree with the shipped one to this fraction of the field's
# largest magnitude. Measured against the shipped bags (written on another CPU), natively and
# under MKL_CBWR=COMPATIBLE / Prescott and AVX2 / Haswell: at most 8.3e-15 (last-bit
# differences of numpy/libm kernels, carried through a 50 s integration of damped dynamics);
# 1e-9 leaves five orders of margin and is far below the realistic sensor noise (~1e-3 of each
# signal), so a real change of the simulation fails it.
BAG_RTOL = 1e-9


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's options."""
    parser.add_argument('--out', default='bags', metavar='DIR',
                        help='output folder (default: ./bags)')
    parser.add_argument('--vehicle', default='config/rpv.yaml', metavar='FILE',
                        help='vehicle parameter file (default: ./config/rpv.yaml)')
    parser.add_argument('--only', nargs='+', metavar='NAME',
                        help=f'regenerate only these bags ({", ".join(SCENARIOS)})')
    parser.add_argument('--compare', metavar='DIR',
                        help="after writing, check each bag's decoded content against "
                             f"DIR/<name> (floats within {BAG_RTOL:g} of the field's scale); "
                             'exit 1 on a difference')


def sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open('rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def _flatten(value: Any, prefix: str, out: dict[str, list[Any]]) -> None:
    """Append every leaf field of a message to ``out[<dotted path>]``."""
    if is_dataclass(value):
        for f in fields(value):
            if f.name != '__msgtype__':
                _flatten(getattr(value, f.name), f'{prefix}.{f.name}' if prefix else f.name, out)
    elif isinstance(value, (list, tuple)) and value and is_dataclass(value[0]):
        for i, item in enumerate(value):
            _flatten(item, f'{prefix}[{i}]', out)
    else:
        out.setdefault(prefix, []).append(value)


def decoded_fields(path: 'str | Path') -> dict[str, dict[str, np.ndarray]]:
    """Topic → field path → values over the topic's messages, from the decoded bag.

    Field paths are dotted (``header.stamp.sec``, ``twist.twist.linear.x``); each array stacks
    the messages along axis 0 (strings as an object array), and ``log_time_ns`` holds the log
    stamps.

    Raises:
        BagError: the bag cannot be read.
    """
    raw: dict[str, dict[str, list[Any]]] = {}
    for topic, log_time, msg in read_messages(path):
        fields_of = raw.setdefault(topic, {})
        fields_of.setdefault('log_time_ns', []).append(log_time)
        _flatten(msg, '', fields_of)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, values in raw.items():
        out[topic] = {}
        for name, column in values.items():
            try:
                out[topic][name] = np.array(column)
            except ValueError:                     # ragged: keep one object per message
                out[topic][name] = np.array(column + [None], dtype=object)[:-1]
    return out


def bag_differences(path: 'str | Path', reference: 'str | Path',
                    rtol: float = BAG_RTOL) -> list[str]:
    """How the decoded content of bag ``path`` differs from ``reference``; empty: the same.

    Topics, field paths, message counts, integers (stamps) and strings must be equal; a float
    field may differ by ``rtol`` × the reference field's largest magnitude. One line per
    difference, naming topic and field.

    Raises:
        BagError: a bag cannot be read.
    """
    mine, theirs = decoded_fields(path), decoded_fields(reference)
    if set(mine) != set(theirs):
        return [f'topics {sorted(mine)} != {sorted(theirs)}']
    out = []
    for topic, ref_fields in theirs.items():
        if set(mine[topic]) != set(ref_fields):
            out.append(f'{topic}: fields {sorted(set(mine[topic]) ^ set(ref_fields))} differ')
            continue
        for name, ref in ref_fields.items():
            value = mine[topic][name]
            where = f'{topic} {name}'
            if value.shape != ref.shape or value.dtype.kind != ref.dtype.kind:
                out.append(f'{where}: shape/type {value.shape} {value.dtype} != '
                           f'{ref.shape} {ref.dtype}')
            elif ref.dtype.kind != 'f':
                if not np.array_equal(value, ref):
                    out.append(f'{where}: values differ')
            else:
                scale = float(np.max(np.abs(ref), initial=0.0))
                error = float(np.max(np.abs(value - ref), initial=0.0))
                if not error <= rtol * scale:
                    out.append(f'{where}: differs by {error:.3g} (tolerance {rtol:g} x '
                               f'{scale:.3g})')
    return out


def _read_manifest(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f'{path}: cannot read the manifest ({exc})') from None
    return manifest if isinstance(manifest, dict) else {}


def run(args: argparse.Namespace) -> int:
    """Simulate and write the bags, then the manifest."""
    names = args.only or list(SCENARIOS)
    flights = [scenario(n) for n in names]
    vehicle = load_vehicle(args.vehicle)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST
    manifest = _read_manifest(manifest_path) if args.only else {}
    entries = manifest.get('bags', {}) if isinstance(manifest.get('bags'), dict) else {}
    for flight in flights:
        record = flight.fly(vehicle)
        bag = write_bag(record, out / flight.name, overwrite=True, compression='zstd')
        entries[flight.name] = {
            'description': flight.description,
            'duration_s': round(record.duration, 3),
            'files': {f.name: sha256(f) for f in sorted(bag.iterdir())},
        }
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(f'{bag}: {record.duration:.1f} s, {size / 1e6:.2f} MB')
    manifest = {
        'generator': 'aero-sysid make-bags',
        'versions': {'aero_sysid': aero_sysid.__version__, 'numpy': np.__version__,
                     'rosbags': version('rosbags'),
                     'python': platform.python_version(), 'platform': sys.platform},
        'vehicle': vehicle.to_parameters(),
        'bags': dict(sorted(entries.items())),
    }
    tmp = manifest_path.with_name(f'.{MANIFEST}.tmp')
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + '\n')
    os.replace(tmp, manifest_path)
    print(f'{manifest_path}: {len(entries)} bags')
    if args.compare is None:
        return 0
    failed = False
    for flight in flights:
        try:
            differences = bag_differences(out / flight.name, Path(args.compare) / flight.name)
        except BagError as exc:
            differences = [str(exc)]
        failed = failed or bool(differences)
        print(f'{flight.name}: ' + ('; '.join(differences) if differences else
                                    f'same decoded content as {args.compare} '
                                    f'(floats within {BAG_RTOL:g} of scale)'))
    return 1 if failed else 0
