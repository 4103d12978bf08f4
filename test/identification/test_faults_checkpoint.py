"""Checkpoints under a SIGKILL mid-write, and the model path kept free of code (issue 7, 14, 17).

A child process saves checkpoints in a loop (resuming from the file's version, as a restarted
trainer does) and is SIGKILLed at seeded random moments while a temporary file is being written.
After every kill the checkpoint loads and is byte for byte one of the complete versions; a
leftover temporary is either refused by ``load_model`` or complete. Corrupt, truncated, pickled
and mismatched files are refused in test_checkpoint.py; the estimator keeping its model when
handed one is in test_faults_nodes.py.
"""

import ast
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from aero_sysid.errors import CheckpointError
from aero_sysid.identification.checkpoint import load_model, model_to_bytes
from aero_sysid.nodes.message_types import message_class, MessageTypeError
from aero_sysid.parameters import read_parameter_file

from model_factories import random_model
from ros_helpers import REPO, wait_for

HIDDEN = (512, 512)        # 6.4 MB checkpoints: a write takes tens of ms
CHILD = f"""
import sys
sys.path.insert(0, {str(REPO / 'test')!r})
from model_factories import random_model
from aero_sysid.identification.checkpoint import load_model, save_model
from aero_sysid.errors import CheckpointError
path = sys.argv[1]
base = random_model({HIDDEN!r}, 'tanh', 3, seed=5)
try:
    version = load_model(path).version          # resume, as a restarted trainer does
except CheckpointError:
    version = 0
print(f'resumed {{version}}', flush=True)
while True:
    version += 1
    save_model(base.with_version(version), path)
    print(version, flush=True)
"""


def _temporaries(path: Path) -> list[Path]:
    return sorted(path.parent.glob(f'.{path.name}.*.tmp'))


def test_sigkill_during_checkpoint_writes_never_damages_the_checkpoint(tmp_path):
    path = tmp_path / 'trainer.pt'
    base = random_model(HIDDEN, 'tanh', 3, seed=5)
    rng = np.random.default_rng(14)
    mid_write, versions = 0, []
    # At least 6 kills, and on until 3 of them landed inside a write (at most 20): on a busy
    # machine a write may finish between seeing its temporary and the kill.
    for attempt in range(20):
        if attempt >= 6 and mid_write >= 3:
            break
        seen = set(_temporaries(path))
        child = subprocess.Popen([sys.executable, '-c', CHILD, str(path)],
                                 stdout=subprocess.PIPE, text=True)
        try:
            resumed = int(child.stdout.readline().split()[1])
            assert resumed == (versions[-1] if versions else 0)
            for _ in range(int(rng.integers(1, 4))):          # let it complete a few saves
                child.stdout.readline()
            assert wait_for(lambda: bool(set(_temporaries(path)) - seen), 10, interval=0.0005)
            time.sleep(rng.uniform(0.0, 0.005))
            child.send_signal(signal.SIGKILL)
            assert child.wait(timeout=10) == -signal.SIGKILL
        finally:
            if child.poll() is None:
                child.kill()
            child.stdout.close()
        loaded = load_model(path)
        assert path.read_bytes() == model_to_bytes(base.with_version(loaded.version))
        assert loaded.version > (versions[-1] if versions else 0)
        versions.append(loaded.version)
        for temporary in sorted(set(_temporaries(path)) - seen):
            mid_write += 1
            data = temporary.read_bytes()
            try:
                left = load_model(temporary)
            except CheckpointError:
                continue                                   # a partial file: refused
            assert data == model_to_bytes(base.with_version(left.version))
    assert mid_write >= 3, 'the kills never landed inside a write'
    assert versions == sorted(versions)


def test_loading_a_model_runs_no_code_path_chosen_by_the_data():
    """Static check of the package: no unpickling, eval or exec; torch.load only weights_only."""
    offences = []
    for source in sorted((REPO / 'aero_sysid').rglob('*.py')):
        tree = ast.parse(source.read_text(), str(source))
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            name = ast.unparse(node.func)
            # YAML is only ever composed into nodes (aero_sysid.parameters), never constructed.
            if name in ('eval', 'exec', 'pickle.load', 'pickle.loads', 'marshal.loads',
                        'yaml.load', 'yaml.unsafe_load', 'yaml.full_load', 'yaml.load_all',
                        'os.system'):
                offences.append(f'{source.name}:{node.lineno} {name}')
            if name == 'torch.load' and not any(
                    k.arg == 'weights_only' and ast.unparse(k.value) == 'True'
                    for k in node.keywords):
                offences.append(f'{source.name}:{node.lineno} torch.load without weights_only')
    assert offences == []


def test_a_python_tag_in_a_parameter_file_stays_text(tmp_path):
    marker = tmp_path / 'pwned'
    f = tmp_path / 'p.yaml'
    f.write_text(f'/**:\n  ros__parameters:\n    x: !!python/object/apply:os.system '
                 f'["touch {marker}"]\n')
    document = read_parameter_file(f)   # composed, never constructed: the tag is ignored
    assert document['/**']['ros__parameters']['x'] == [f'touch {marker}']
    assert not marker.exists()


@pytest.mark.parametrize('type_name', ['os/path/join', 'os/msg/system', 'std_msgs/msg/__init__',
                                       'std_msgs/msg/../../os', 'std_msgs/srv/Empty'])
def test_a_bag_type_name_cannot_import_arbitrary_code(type_name):
    with pytest.raises(MessageTypeError):
        message_class(type_name)
    assert message_class('std_msgs/msg/String').__name__ == 'String'
