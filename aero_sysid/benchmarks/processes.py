"""Child processes for the DDS benchmarks: nodes, the driver, and their peak memory.

Every child gets a ROS environment of its own (a domain id unique to this run, discovery on
loopback only, logs in the benchmark folder) and is stopped with SIGINT, then killed if it
does not exit; :class:`ChildProcess` is a context manager so nothing outlives the benchmark.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
from typing import Any, Mapping, Optional, Sequence

import yaml

KB_PER_MIB = 1024.0


def ros_environment(log_dir: Path) -> dict[str, str]:
    """This process's environment plus ROS settings that isolate the benchmark graph.

    The domain id is the caller's ``ROS_DOMAIN_ID`` when set (tests set one per run), else one
    derived from the process id; discovery is limited to this machine's loopback.
    """
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(120 + os.getpid() % 100))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = str(log_dir / 'ros')
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def node_command(module: str, parameters: Mapping[str, str] = {},
                 params_files: Sequence[Path] = ()) -> list[str]:
    """Command line that runs ``main()`` of ``module`` with ROS arguments.

    ``parameters`` become ``-p name:=value`` (which ROS ranks below a parameter file's
    node section, see :func:`write_node_parameters`); each of ``params_files`` becomes a
    ``--params-file``, later files overriding earlier ones.
    """
    cmd = [sys.executable, '-c', f'import sys; from {module} import main; sys.exit(main())',
           '--ros-args']
    for path in params_files:
        cmd += ['--params-file', str(path)]
    for name, value in parameters.items():
        cmd += ['-p', f'{name}:={value}']
    return cmd


def write_node_parameters(path: Path, node: str, values: Mapping[str, Any]) -> Path:
    """Write a parameter file setting ``values`` in the section of ``node``; returns ``path``.

    Needed to override a value that the vehicle file sets in the node's own section: ROS lets
    a node section win over ``-p`` on the command line, but a later file wins over an earlier.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node: {'ros__parameters': dict(values)}}))
    return path


def status_kb(pid: int, key: str) -> float:
    """A ``/proc/<pid>/status`` memory field (e.g. 'VmHWM', 'VmRSS') in kB; NaN if unreadable."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith(key + ':'):
                return float(line.split()[1])
    except OSError:
        pass
    return float('nan')


class ChildProcess:
    """A child process with its output in ``log_dir/<name>.log``; stopped on ``__exit__``."""

    def __init__(self, name: str, cmd: Sequence[str], env: Mapping[str, str],
                 log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        log_dir.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open('w')
        self.proc = subprocess.Popen(list(cmd), env=dict(env), stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def __enter__(self) -> 'ChildProcess':
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.proc.poll() is None

    def peak_rss_mb(self) -> float:
        """Peak resident set size so far (VmHWM), MiB."""
        return status_kb(self.proc.pid, 'VmHWM') / KB_PER_MIB

    def rss_mb(self) -> float:
        """Current resident set size (VmRSS), MiB."""
        return status_kb(self.proc.pid, 'VmRSS') / KB_PER_MIB

    def wait(self, timeout: float) -> Optional[int]:
        """Wait up to ``timeout`` s for the process to end; its exit code, or None if running."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout: float = 5.0) -> Optional[int]:
        """SIGINT, then SIGKILL after ``timeout`` s; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            if self.wait(timeout) is None:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def log_tail(self, lines: int = 5) -> str:
        """The last lines of the process's output (for error messages)."""
        self._log.flush()
        try:
            return '\n'.join(self.log_path.read_text().splitlines()[-lines:])
        except OSError:
            return ''
