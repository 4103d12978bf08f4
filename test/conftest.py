"""Test-session environment: isolated ROS logging and discovery, one torch thread, seeds.

Set before any test imports rclpy: ROS logs go to a temporary folder (not ~/.ros/log), discovery
stays on loopback, and a domain id unique to this run keeps parallel runs from cross-talking.
Child processes started by tests inherit this environment.
"""

import os
from pathlib import Path
import tempfile

import pytest

_RUN_DIR = Path(tempfile.mkdtemp(prefix='aero_sysid_test_'))
os.environ['ROS_LOG_DIR'] = str(_RUN_DIR / 'ros_log')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ['MPLBACKEND'] = 'Agg'
os.environ.setdefault('OMP_NUM_THREADS', '1')

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='session')
def repo_root() -> Path:
    """The source tree's top folder."""
    return REPO


@pytest.fixture(scope='session')
def vehicle_file() -> Path:
    """The shipped RPV parameter file."""
    return REPO / 'config' / 'rpv.yaml'



@pytest.fixture(scope='session')
def vehicle(vehicle_file: Path):
    """The shipped RPV's vehicle constants."""
    from aero_sysid.parameters import load_vehicle

    return load_vehicle(vehicle_file)


@pytest.fixture(scope='session')
def bags() -> Path:
    """The shipped bags folder; a bag its manifest lists but missing fails (they ship)."""
    import json

    path = REPO / 'bags'
    names = json.loads((path / 'MANIFEST.json').read_text())['bags']
    missing = [n for n in names if not (path / n / 'metadata.yaml').exists()]
    if missing:
        pytest.fail(f'shipped bags missing: {", ".join(missing)} (aero-sysid make-bags)')
    return path

@pytest.fixture
def context():
    """A private rclpy context for in-process node tests, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
