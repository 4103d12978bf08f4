"""Helpers for the tests that start ROS 2 processes: colcon build, graph probe, clean stop.

Child processes inherit the environment conftest.py set (ROS_LOG_DIR, ROS_DOMAIN_ID,
ROS_AUTOMATIC_DISCOVERY_RANGE) and the venv's LD_LIBRARY_PATH bootstrap.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable, Optional, Sequence
import uuid

import rclpy
from rclpy.context import Context

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PY_SITE = f'lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages'


def colcon_build(work: Path) -> Path:
    """Build the package with colcon into ``work``; return the package's install prefix."""
    result = subprocess.run(
        [str(BIN / 'colcon'), '--log-base', str(work / 'log'), 'build', '--base-paths', str(REPO),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
        cwd=work, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install' / 'aero_sysid'


def installed_env(prefix: Path) -> dict[str, str]:
    """The environment a sourced install gives: AMENT_PREFIX_PATH and PYTHONPATH."""
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix)] + [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p])
    env['PYTHONPATH'] = os.pathsep.join(
        [str(prefix / PY_SITE)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    return env


def unique(name: str) -> str:
    """``name`` with a random suffix, so parallel runs never see each other's nodes."""
    return f'{name}_{uuid.uuid4().hex[:8]}'


def wait_for(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds (True) or ``timeout`` s pass (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def start(cmd: Sequence[str], env: Optional[dict[str, str]] = None,
          cwd: Optional[Path] = None) -> subprocess.Popen:
    """Start a child process with its output captured as text."""
    return subprocess.Popen([str(c) for c in cmd], env=env, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def interrupt(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[int, str, str]:
    """Send SIGINT and wait; return (exit code, stdout, stderr). Kills it after ``timeout``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return -9, out, err
    return proc.returncode, out, err


class GraphProbe:
    """An rclpy node in its own context that looks at the ROS graph."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(unique('probe'), context=self.context)

    def node_names(self) -> list[str]:
        """Names of the nodes visible now."""
        return self.node.get_node_names()

    def node_ready(self, name: str) -> bool:
        """Whether node ``name`` has finished construction: its /diagnostics publisher is up.

        Every aero_sysid node creates that publisher last.
        """
        if name not in self.node_names():
            return False
        topics = self.node.get_publisher_names_and_types_by_node(name, '/')
        return any(topic == '/diagnostics' for topic, _ in topics)

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid``, MiB."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise AssertionError('no VmRSS')


def start_estimator(folder: Path, vehicle_parameters: dict, model: Path,
                    *extra: str) -> tuple[subprocess.Popen, str]:
    """The estimator executable on a vehicle-only parameter file and a model file.

    Returns the process and its unique node name; ``extra`` are more ``--ros-args`` words.
    """
    import yaml

    params = folder / 'vehicle.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'vehicle': vehicle_parameters}}}))
    name = unique('estimator')
    proc = start([BIN / 'estimator', '--ros-args', '--params-file', params,
                  '-p', f'model:={model}', '-p', 'use_model_topic:=false', *extra,
                  '-r', f'__node:={name}'])
    return proc, name
