"""Figure 6: peak resident memory of each node at steady state, and what torch alone costs.

The nodes run as the launch file runs them (one process each, the vehicle parameter file, the
estimator given the model file) while the driver feeds them state samples at 100 Hz; after
``feed_s`` seconds each node's peak RSS (``VmHWM``) is read. The estimator and the trainer are
also measured at the end of their own benchmark runs (see :mod:`.suite`). For scale, the same
is read for a bare Python and for a Python that only imports torch.
"""

from pathlib import Path
import subprocess
import sys
import time
from typing import Mapping

from aero_sysid.benchmarks.node_latency import ESTIMATOR_MODULE, run_driver, SEQUENCE_RATE_HZ
from aero_sysid.benchmarks.processes import (
    ChildProcess,
    KB_PER_MIB,
    node_command,
    ros_environment,
    write_node_parameters,
)
from aero_sysid.benchmarks.state_sequence import synthetic_flight

NODE_MODULES = {
    'sampler': 'aero_sysid.nodes.sampler_node',
    'trainer': 'aero_sysid.nodes.trainer_node',
    'estimator': ESTIMATOR_MODULE,
}
# VmHWM of the process's own memory map: ru_maxrss would carry over the RSS of the forked
# parent (Linux keeps the larger across execve).
_PEAK_RSS = ("print(next(line.split()[1] for line in open('/proc/self/status') "
             "if line.startswith('VmHWM:')))")


def python_peak_rss_mb(imports: Mapping[str, str]) -> dict[str, float]:
    """Peak RSS (MiB) of fresh Pythons, one per entry, each running its ``imports`` code.

    E.g. ``{'python_torch': 'import torch', 'python_bare': ''}``; the Pythons run at once.
    """
    procs = {name: subprocess.Popen([sys.executable, '-c', f'{code}\n{_PEAK_RSS}'],
                                    stdout=subprocess.PIPE, text=True)
             for name, code in imports.items()}
    out = {}
    for name, proc in procs.items():
        stdout, _ = proc.communicate(timeout=120)
        if proc.returncode != 0:
            raise RuntimeError(f'python with {imports[name]!r} failed (exit {proc.returncode})')
        out[name] = float(stdout.split()[-1]) / KB_PER_MIB
    return out


def node_peak_rss_mb(vehicle_file: Path, model_file: Path, work: Path, *, feed_s: float,
                     nodes: Mapping[str, str] = NODE_MODULES) -> dict[str, float]:
    """Peak RSS (MiB) of each node after ``feed_s`` s of 100 Hz state input, all running."""
    subscribers = sum(1 for m in nodes.values() if m != NODE_MODULES['trainer'])
    if not subscribers:
        raise ValueError('no node that subscribes to the state topics to feed')
    work.mkdir(parents=True, exist_ok=True)
    env = ros_environment(work / 'logs')
    count = max(1, int(feed_s * SEQUENCE_RATE_HZ))
    seq = synthetic_flight(1000 + count, SEQUENCE_RATE_HZ)
    path = work / 'memory_sequence.npz'
    seq.save(path)
    model = write_node_parameters(work / 'estimator.yaml', 'estimator',
                                  {'model': str(model_file)})
    children = []
    try:
        for name, module in nodes.items():
            files = (vehicle_file, model) if module == ESTIMATOR_MODULE else (vehicle_file,)
            children.append(ChildProcess(f'memory_{name}',
                                         node_command(module, params_files=files), env,
                                         work / 'logs'))
        time.sleep(0.5)
        run_driver(path, [(SEQUENCE_RATE_HZ, count)], work, env, name='memory',
                   subscribers=subscribers)
        for child in children:
            if not child.alive():
                raise RuntimeError(f'{child.name} exited: {child.log_tail()} '
                                   f'(log: {child.log_path})')
        return {name: child.peak_rss_mb() for name, child in zip(nodes, children)}
    finally:
        for child in children:
            child.stop()
