"""``colcon build`` then ``ros2 run aero_sysid <exe>``, resolved the way ros2run does it.

There is no ros2 CLI here, so the test does what ``ros2 run`` does: find the package prefix
through the ament index (AMENT_PREFIX_PATH of the colcon install), take
``<prefix>/lib/aero_sysid/<exe>`` and execute it with ``--ros-args``. Each node must appear in
the ROS graph (seen from this process) and exit with status 0 on SIGINT.
"""

import os
from pathlib import Path

from ament_index_python.packages import get_package_prefix
import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.identification.checkpoint import save_model
from aero_sysid.sampling.samples import DEFAULT_COEFFICIENTS, DEFAULT_INPUTS

from model_factories import fitted_model
from ros_helpers import colcon_build, GraphProbe, installed_env, interrupt, start, unique, wait_for

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return colcon_build(tmp_path_factory.mktemp('colcon'))


@pytest.fixture(scope='module')
def probe():
    graph = GraphProbe()
    yield graph
    graph.close()


def _ros2_run_path(prefix: Path, executable: str, monkeypatch: pytest.MonkeyPatch) -> Path:
    """What ``ros2 run aero_sysid <executable>`` would execute."""
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    package_prefix = Path(get_package_prefix('aero_sysid'))
    path = package_prefix / 'lib' / 'aero_sysid' / executable
    assert path.is_file() and os.access(path, os.X_OK), path
    return path


def _params(prefix: Path) -> Path:
    return prefix / 'share' / 'aero_sysid' / 'config' / 'rpv.yaml'


@pytest.fixture(scope='module')
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    x = np.random.default_rng(3).normal(size=(50, len(DEFAULT_INPUTS)))
    path = tmp_path_factory.mktemp('model') / 'model.pt'
    save_model(fitted_model(DEFAULT_INPUTS, DEFAULT_COEFFICIENTS, x), path)
    return path


@pytest.mark.parametrize('executable', ['sampler', 'trainer', 'estimator', 'controller',
                                        'lateral_controller'])
def test_node_comes_up_and_stops_cleanly_on_sigint(prefix, probe, model_file, monkeypatch,
                                                   executable):
    path = _ros2_run_path(prefix, executable, monkeypatch)
    name = unique(executable)
    extra = ['-p', f'model:={model_file}'] if executable == 'estimator' else []
    proc = start([path, '--ros-args', '--params-file', _params(prefix), *extra,
                  '-r', f'__node:={name}'], env=installed_env(prefix))
    try:
        up = wait_for(lambda: probe.node_ready(name) or proc.poll() is not None, 20)
        assert up and proc.poll() is None, proc.stderr.read() if proc.poll() is not None else ''
    finally:
        code, _, err = interrupt(proc, timeout=10)
    assert code == 0, err
    assert 'Traceback' not in err
    if executable == 'estimator':
        assert 'model version 1 from' in err


def test_bootstrap_re_exec_keeps_the_pid_for_sigint(prefix, probe, monkeypatch):
    """Started without the venv's LD_LIBRARY_PATH, the node still comes up and stops.

    The wheel bootstrapper re-executes the interpreter with the library path set; execve keeps
    the pid, so SIGINT still reaches the node.
    """
    path = _ros2_run_path(prefix, 'sampler', monkeypatch)
    env = installed_env(prefix)
    for key in ('LD_LIBRARY_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE'):
        env.pop(key, None)
    name = unique('sampler')
    proc = start([path, '--ros-args', '--params-file', _params(prefix), '-r', f'__node:={name}'],
                 env=env)
    try:
        assert wait_for(lambda: probe.node_ready(name) or proc.poll() is not None, 20)
        assert proc.poll() is None
    finally:
        code, _, err = interrupt(proc, timeout=10)
    assert code == 0, err


def test_every_console_script_is_installed(prefix):
    import re
    setup = (Path(__file__).resolve().parents[1] / 'setup.py').read_text()
    for name in re.findall(r"'([\w-]+) = [\w.]+:\w+'", setup):
        assert (prefix / 'lib' / 'aero_sysid' / name).is_file(), name


def test_run_command_hosts_the_three_nodes(prefix, probe, monkeypatch):
    path = _ros2_run_path(prefix, 'aero-sysid', monkeypatch)
    proc = start([path, 'run', '--params-file', _params(prefix)], env=installed_env(prefix))
    try:
        names = ('sampler', 'trainer', 'estimator')
        up = wait_for(lambda: all(probe.node_ready(n) for n in names) or proc.poll() is not None,
                      20)
        assert up and proc.poll() is None
    finally:
        code, _, err = interrupt(proc, timeout=10)
    assert code == 0, err


def test_the_shipped_files_are_found_where_the_ament_index_puts_them(prefix, monkeypatch):
    from ament_index_python.packages import get_package_share_directory

    from aero_sysid import shipped

    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(['/nonexistent', str(prefix)]))
    assert shipped.installed_share() == Path(get_package_share_directory('aero_sysid'))
    monkeypatch.setattr(shipped, 'SOURCE_ROOT', Path('/nonexistent'))
    assert shipped.shipped_path('config/rpv.yaml') == prefix / 'share/aero_sysid/config/rpv.yaml'
    monkeypatch.setenv('AMENT_PREFIX_PATH', '/nonexistent')
    with pytest.raises(ConfigError, match='is not on AMENT_PREFIX_PATH'):
        shipped.shipped_path('config/rpv.yaml')
