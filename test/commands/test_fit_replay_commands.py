"""``aero-sysid fit`` and ``aero-sysid replay`` on a small analytic flight: outputs and refusals.

Each command runs as a child process (its exit status and stderr are part of the contract).
The numbers of replay are checked against the live node in test_nodes_pipeline.py.
"""

from pathlib import Path
import subprocess

import numpy as np
import pytest

from aero_sysid.identification.checkpoint import load_model
from aero_sysid.messages.bagio import BagWriter, read_messages
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig

from flight_messages import AnalyticFlight
from ros_helpers import BIN, REPO

PARAMS = REPO / 'config' / 'rpv.yaml'
PERIODS = {'imu': 0.01, 'odom': 0.01, 'controls': 0.01, 'thrust': 0.01}


def _cli(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / 'aero-sysid'), *map(str, args)], capture_output=True,
                          text=True, timeout=120)


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('fit') / 'flight'
    with BagWriter(path, 'sqlite3') as writer:
        for kind, t_ns, msg in AnalyticFlight().messages(PERIODS, 4.0):
            writer.write(kind, t_ns, msg)
    return path


@pytest.fixture(scope='module')
def model(bag: Path) -> Path:
    out = bag.parent / 'model.pt'
    result = _cli('fit', bag, '--vehicle', PARAMS, '--model', out, '--hidden', '4',
                  '--ensemble', '1', '--epochs', '50', '--seed', '3')
    assert result.returncode == 0, result.stderr
    assert '400 samples from 1 bag(s)' in result.stdout
    return out


def test_fit_writes_a_model_trained_on_the_sampler_section(model):
    m = load_model(model)
    assert m.input_names == ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')
    assert m.output_names == ('CL', 'CD', 'Cm')
    assert m.config.hidden == (4,) and m.config.members == 1
    assert m.config.metadata['training']['seed'] == 3


def test_fit_refuses_an_existing_output_and_bad_options(bag, model):
    before = model.read_bytes()
    for args, expected in ((['--hidden', '4'], 'output exists'),
                           (['--overwrite', '--hidden', '0'], 'training.hidden must be')):
        result = _cli('fit', bag, '--vehicle', PARAMS, '--model', model, *args)
        assert result.returncode == 2 and expected in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
    assert model.read_bytes() == before


def test_replay_writes_one_estimate_per_sample_at_the_sample_stamp(bag, model, tmp_path):
    out = tmp_path / 'estimates'
    result = _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', out,
                  '--storage', 'sqlite3')
    assert result.returncode == 0, result.stderr
    causal = sample_bag(bag, load_vehicle(PARAMS), SamplerConfig(with_coefficients=False))
    by_topic: dict[str, list] = {}
    for topic, t_ns, _ in read_messages(out):
        by_topic.setdefault(topic, []).append(t_ns)
    assert set(by_topic) == {'coefficients', 'derivatives', 'estimate_status'}
    for stamps in by_topic.values():
        assert np.array_equal(stamps, np.round(causal.stamps * 1e9).astype(np.int64))


def test_replay_refuses_a_corrupt_model_without_output(bag, model, tmp_path):
    broken = tmp_path / 'broken.pt'
    broken.write_bytes(model.read_bytes()[:-64])
    out = tmp_path / 'estimates'
    result = _cli('replay', bag, '--vehicle', PARAMS, '--model', broken, '--out', out)
    assert result.returncode == 2
    assert f'model checkpoint {broken}' in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists() and not any(tmp_path.glob('.estimates*'))
