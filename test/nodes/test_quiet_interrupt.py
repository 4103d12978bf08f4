"""Ctrl-C at any point of a node's or command's start-up is quiet: no traceback, a clean exit.

Start-up spans the imports (torch and rclpy: seconds), the construction and the first spins; the
signal is sent at two points of it. Before the fix the trainer and estimator printed a
KeyboardInterrupt traceback for a Ctrl-C in their first ~4 s, and a node interrupted inside a
callback a FATAL one.
"""

import signal
import subprocess
import time

import pytest

from ros_helpers import BIN, REPO

pytestmark = pytest.mark.ros

PARAMS = REPO / 'config' / 'rpv.yaml'
COMMANDS = {
    'trainer': [BIN / 'trainer', '--ros-args', '--params-file', PARAMS],
    'estimator': [BIN / 'estimator', '--ros-args', '--params-file', PARAMS],
    'controller': [BIN / 'controller', '--ros-args', '--params-file', PARAMS],
    'run': [BIN / 'aero-sysid', 'run', '--params-file', PARAMS],
    'play': [BIN / 'aero-sysid', 'play', REPO / 'bags' / 'validation_noisy'],
}


@pytest.mark.parametrize('delay_s', [0.8, 2.5])
@pytest.mark.parametrize('name', sorted(COMMANDS))
def test_ctrl_c_during_start_up_is_quiet(name, delay_s):
    # A terminal's Ctrl-C reaches a program whose SIGINT is at its default. A suite run as a
    # background job (`make test &` in a script) ignores SIGINT, and an ignored signal stays
    # ignored across exec: the child would miss a Ctrl-C sent before its handler is installed.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([str(c) for c in COMMANDS[name]], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert 'Traceback' not in err and 'Exception in' not in err, err
    # 0: stopped by the node's own handling; -SIGINT: interrupted while importing (the shell's
    # 130); 130: the CLI's 'interrupted' exit.
    assert proc.returncode in (0, -signal.SIGINT, 130), (proc.returncode, err)
    if name in ('run', 'play') and proc.returncode == 130:
        assert err.strip().splitlines() == [f'aero-sysid {name}: interrupted'], err
