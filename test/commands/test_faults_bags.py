"""Broken bags and outputs through ``aero-sysid replay``, ``fit`` and ``play`` (issue 7, 11-12).

Every fault is a hand-made broken copy of a small good bag, on both storages. The contract: exit
status 2, exactly one line on stderr naming the bag and the problem, no traceback, no output
written. The matrix runs ``aero_sysid.cli.main`` in this process (the same code as the console
script, without paying for a Python start per case); a few cases also run the real console
script. A replay killed midway leaves nothing at ``--out``, and the next run succeeds.
"""

from pathlib import Path
import re
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from aero_sysid import cli
from aero_sysid.errors import BagError
from aero_sysid.identification.checkpoint import save_model
from aero_sysid.messages.bagio import bag_topics, BagWriter, read_messages
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig

from flight_messages import AnalyticFlight
from model_factories import fitted_model
from ros_helpers import BIN, REPO, wait_for

PARAMS = REPO / 'config' / 'rpv.yaml'
STORAGES = ('mcap', 'sqlite3')
EXTENSION = {'mcap': 'mcap', 'sqlite3': 'db3'}
KINDS = ('imu', 'odom', 'controls', 'thrust')
OPEN = 'cannot open bag'
DAMAGED = f'({OPEN}|bag is truncated or corrupt|cannot deserialise)'


def _data(bag: Path) -> Path:
    return next(p for p in bag.iterdir() if p.name != 'metadata.yaml')


def _edit_metadata(old: str, new: str):
    def edit(bag: Path) -> None:
        meta = bag / 'metadata.yaml'
        text = meta.read_text()
        assert old in text
        meta.write_text(text.replace(old, new))
    return edit


def _flip_middle(bag: Path) -> None:
    data = bytearray(_data(bag).read_bytes())
    for i in range(len(data) // 3, len(data) // 3 + 2000):
        data[i] ^= 0x5A
    _data(bag).write_bytes(bytes(data))


# fault -> (how to break a copy of the good bag, what the error line must say)
FAULTS = {
    'no_metadata': (lambda bag: (bag / 'metadata.yaml').unlink(), 'no metadata.yaml'),
    'truncated': (lambda bag: _data(bag).write_bytes(_data(bag).read_bytes()[:5000]), DAMAGED),
    'empty_storage_file': (lambda bag: _data(bag).write_bytes(b''), OPEN),
    'garbage_storage_file': (lambda bag: _data(bag).write_bytes(
        np.random.default_rng(5).bytes(20000)), OPEN),
    'corrupt_body': (_flip_middle, DAMAGED),
    'missing_storage_file': (lambda bag: _data(bag).unlink(), 'database files are missing'),
    'unsupported_version': (_edit_metadata('version: 9', 'version: 99'),
                            'version 99 not supported'),
    'unsupported_storage': (lambda bag: _edit_metadata(
        f'storage_identifier: {bag.name.split("_")[-1]}', 'storage_identifier: rocksdb')(bag),
        "Storage plugin 'rocksdb' not supported"),
    'unsupported_compression': (lambda bag: (
        _edit_metadata("compression_format: ''", 'compression_format: lz4')(bag),
        _edit_metadata("compression_mode: ''", 'compression_mode: FILE')(bag)),
        "Compression format 'lz4' is not supported"),
    'unreadable_metadata': (lambda bag: (bag / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information: [\n  version: 9\n'), OPEN),
}


@pytest.fixture(scope='module')
def good(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('bags')
    bags = {}
    messages = AnalyticFlight().messages({k: 0.01 for k in KINDS}, 1.5)
    for storage in STORAGES:
        bags[storage] = root / f'good_{storage}'
        with BagWriter(bags[storage], storage) as writer:
            for kind, t_ns, msg in messages:
                writer.write(kind, t_ns, msg)
    bags['imu_only'] = root / 'imu_only'
    with BagWriter(bags['imu_only'], 'mcap') as writer:
        for kind, t_ns, msg in messages:
            if kind == 'imu':
                writer.write(kind, t_ns, msg)
    samples = sample_bag(bags['mcap'], load_vehicle(PARAMS),
                         SamplerConfig(with_coefficients=False))
    bags['model'] = root / 'model.pt'
    save_model(fitted_model(samples.input_names, ('CL', 'CD', 'Cm'), samples.inputs),
               bags['model'])
    return bags


def _broken(good: dict[str, Path], fault: str, storage: str, tmp_path: Path) -> Path:
    bag = tmp_path / f'broken_{storage}'
    shutil.copytree(good[storage], bag)
    FAULTS[fault][0](bag)
    return bag


def _command(name: str, bag: Path, good: dict[str, Path], tmp_path: Path) -> list[str]:
    if name == 'replay':
        return ['replay', str(bag), '--vehicle', str(PARAMS), '--model', str(good['model']),
                '--out', str(tmp_path / 'out')]
    if name == 'fit':
        return ['fit', str(bag), '--vehicle', str(PARAMS), '--model', str(tmp_path / 'fit.pt'),
                '--epochs', '1', '--hidden', '2', '--ensemble', '1']
    return ['play', str(bag), '--rate', '100']


def _one_error_line(text: str, command: str, bag: Path, problem: str) -> None:
    lines = text.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f'aero-sysid {command}: error: {bag}')
    assert re.search(problem, lines[0]), lines[0]
    assert 'Traceback' not in text


def _nothing_written(tmp_path: Path) -> None:
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'fit.pt').exists()
    assert not list(tmp_path.glob('.out*')) and not list(tmp_path.glob('.fit.pt*'))


def _cases() -> list:
    """Every fault x storage x command.

    Play meets a damaged body only once it has started (a DDS participant exists by then), so
    that case is marked ``ros``.
    """
    cases = []
    for fault in sorted(FAULTS):
        for storage in STORAGES:
            for command in ('replay', 'fit', 'play'):
                starts = (fault, storage, command) == ('corrupt_body', 'mcap', 'play')
                cases.append(pytest.param(fault, storage, command,
                                          marks=[pytest.mark.ros] if starts else []))
    return cases


@pytest.mark.parametrize('fault, storage, command', _cases())
def test_a_broken_bag_is_one_error_line_and_no_output(good, tmp_path, capsys, fault, storage,
                                                      command):
    bag = _broken(good, fault, storage, tmp_path)
    assert cli.main(_command(command, bag, good, tmp_path)) == 2
    captured = capsys.readouterr()
    _one_error_line(captured.err, command, bag, FAULTS[fault][1])
    _nothing_written(tmp_path)
    # The command is still usable: the good bag goes through the same code afterwards.
    if command == 'replay':
        assert cli.main(_command(command, good[storage], good, tmp_path)) == 0
        assert len([t for t, _, _ in read_messages(tmp_path / 'out')
                    if t == 'estimate_status']) == 150


@pytest.mark.parametrize('command', ['replay', 'fit'])
def test_a_bag_without_the_required_topics_is_refused(good, tmp_path, capsys, command):
    assert cli.main(_command(command, good['imu_only'], good, tmp_path)) == 2
    _one_error_line(capsys.readouterr().err, command, good['imu_only'],
                    r'required topic\(s\) missing: controls, odom')
    _nothing_written(tmp_path)


def test_play_of_topics_not_in_the_bag_is_refused(good, capsys):
    assert cli.main(['play', str(good['imu_only']), '--topics', 'odom']) == 2
    _one_error_line(capsys.readouterr().err, 'play', good['imu_only'],
                    r'topic\(s\) not in the bag: /odom')


@pytest.mark.parametrize('command, fault', [('replay', 'truncated'), ('fit', 'no_metadata'),
                                            ('play', 'unsupported_compression')])
def test_the_console_script_exits_2_with_one_line(good, tmp_path, command, fault):
    bag = _broken(good, fault, 'mcap', tmp_path)
    result = subprocess.run([str(BIN / 'aero-sysid'), *_command(command, bag, good, tmp_path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    _one_error_line(result.stderr, command, bag, FAULTS[fault][1])
    _nothing_written(tmp_path)


def test_an_existing_output_is_never_clobbered(good, tmp_path, capsys):
    out = tmp_path / 'out'
    args = _command('replay', good['mcap'], good, tmp_path)
    assert cli.main(args) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert cli.main(args) == 2
    assert 'output exists (use --overwrite to replace it)' in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert cli.main(args + ['--overwrite', '--storage', 'sqlite3']) == 0
    assert [p.suffix for p in out.iterdir() if p.name != 'metadata.yaml'] == ['.db3']


def _long_flight(out: Path, copies: int) -> Path:
    """The shipped baseline flight's state topics flown ``copies`` times, a minute apart."""
    bag = REPO / 'bags' / 'baseline_noisy'
    types = bag_topics(bag)
    with BagWriter(out, 'mcap') as writer:
        for k in range(copies):
            for topic, t_ns, data in read_messages(bag, topics=KINDS, serialised=True):
                data = bytearray(data)   # header.stamp.sec: the payload's first int32 (LE CDR)
                sec = int.from_bytes(data[4:8], 'little') + 60 * k
                data[4:8] = sec.to_bytes(4, 'little')
                writer.write_serialised(topic, types[topic], t_ns + 60 * k * 10**9, bytes(data))
    return out


def test_a_replay_killed_midway_leaves_no_output_that_looks_complete(good, tmp_path):
    bag = _long_flight(tmp_path / 'long', 8)    # 400 s at 100 Hz: a few seconds of replay
    out = tmp_path / 'out'
    staging = tmp_path / '.out.partial'
    args = [str(BIN / 'aero-sysid'), *_command('replay', bag, good, tmp_path)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: any(p.stat().st_size > 0 for p in staging.glob('out/*')), 30)
        time.sleep(0.3)
        assert proc.poll() is None, 'replay finished before it could be killed'
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists()
    with pytest.raises(BagError, match='no metadata.yaml'):   # what is left is not a bag
        list(read_messages(staging / 'out'))
    # The next run replaces the leftovers and completes.
    result = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert not staging.exists()
    assert sum(1 for t, _, _ in read_messages(out) if t == 'estimate_status') > 8 * 5000
