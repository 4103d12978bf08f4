"""``aero-sysid make-bags``: regenerate the shipped bags bit for bit, and their MANIFEST.json.

Every flight in :data:`aero_sysid.sim.scenarios.SCENARIOS` is simulated and written as a
zstd-compressed mcap rosbag2 ``DIR/<name>/``; ``DIR/MANIFEST.json`` records each file's sha256,
each flight's one-line description and duration, the vehicle constants and the versions that
produced the bytes (the same versions on the same platform reproduce them exactly). With
``--only`` the named bags are rewritten and their manifest entries updated in place.
"""

import argparse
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
from aero_sysid.errors import ConfigError
from aero_sysid.sampling.vehicle import load_vehicle
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.scenarios import scenario, SCENARIOS

MANIFEST = 'MANIFEST.json'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's options."""
    parser.add_argument('--out', default='bags', metavar='DIR',
                        help='output folder (default: ./bags)')
    parser.add_argument('--vehicle', default='config/rpv.yaml', metavar='FILE',
                        help='vehicle parameter file (default: ./config/rpv.yaml)')
    parser.add_argument('--only', nargs='+', metavar='NAME',
                        help=f'regenerate only these bags ({", ".join(SCENARIOS)})')


def sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open('rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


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
    return 0
