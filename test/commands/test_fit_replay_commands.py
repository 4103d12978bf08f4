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
from aero_sysid.sampling.samples import AXES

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
    # Every derivative at the flight's median condition, with ±2σ and a verdict.
    verdicts = result.stdout.split('derivatives at the median condition, ±2σ:')[1]
    assert len(verdicts.strip().splitlines()) == 3 * 5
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


@pytest.mark.parametrize('option', ['--correct-roll-gust', '--correct-input-noise'])
def test_fit_refuses_a_slope_correction_without_a_linear_path(bag, tmp_path, option):
    # The correction lives in the linear path's weights; without one, fit says so up front
    # rather than dropping the σ after training.
    params = tmp_path / 'no_linear.yaml'
    params.write_text(PARAMS.read_text().replace(
        '      hidden: [32, 32]\n', '      hidden: [32, 32]\n      linear_path: false\n', 1))
    out = tmp_path / 'model.pt'
    result = _cli('fit', bag, '--vehicle', params, '--model', out, option)
    assert result.returncode == 2 and 'training.linear_path' in result.stderr
    assert option in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not out.exists()


def test_replay_writes_one_estimate_per_sample_at_the_sample_stamp(bag, model, tmp_path):
    out = tmp_path / 'estimates'
    result = _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', out,
                  '--storage', 'sqlite3')
    assert result.returncode == 0, result.stderr
    causal = sample_bag(bag, load_vehicle(PARAMS), SamplerConfig(with_coefficients=False))
    by_topic: dict[str, list] = {}
    for topic, t_ns, _ in read_messages(out):
        by_topic.setdefault(topic, []).append(t_ns)
    assert set(by_topic) == {'coefficients', 'derivatives', 'coefficients_std',
                             'derivatives_std', 'estimate_status'}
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


def test_fit_axes_lateral_and_replay_takes_the_names_from_the_model(bag, tmp_path):
    model = tmp_path / 'lateral.pt'
    result = _cli('fit', bag, '--vehicle', PARAMS, '--model', model, '--axes', 'lateral',
                  '--hidden', '4', '--ensemble', '1', '--epochs', '5', '--seed', '3',
                  '--correct-roll-gust')
    assert result.returncode == 0, result.stderr
    # The package's simulator flies no rotational gusts, and its file says so
    # (sampler.roll_gust false): nothing to correct, and fit says why.
    assert 'no roll-gust correction: the samples carry no roll-gust exposure' in result.stdout
    m = load_model(model)
    assert (m.input_names, m.output_names) == AXES['lateral']
    # A parameter file that names no inputs or coefficients: replay uses the model's.
    silent = tmp_path / 'vehicle.yaml'
    silent.write_text('\n'.join(line for line in PARAMS.read_text().splitlines()
                                if not line.lstrip().startswith(('sampler:', 'inputs:',
                                                                 'coefficients:'))))
    out = tmp_path / 'estimates'
    result = _cli('replay', bag, '--vehicle', silent, '--model', model, '--out', out,
                  '--storage', 'sqlite3')
    assert result.returncode == 0, result.stderr
    # The shipped file states the longitudinal names: the lateral model is refused.
    result = _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', out,
                  '--overwrite')
    assert result.returncode == 2 and 'differ from the expected' in result.stderr


def test_replay_windows_keep_exactly_the_full_replays_estimates_inside_them(bag, model,
                                                                              tmp_path):
    full, part = tmp_path / 'full', tmp_path / 'part'
    assert _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', full).returncode \
        == 0
    result = _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', part,
                  '--segment', '0.5:1.5', '--segment', '2.5:3.0')
    assert result.returncode == 0, result.stderr
    start = min(t for _, t, _ in read_messages(bag))
    inside = [(topic, t, bytes(raw)) for topic, t, raw in read_messages(full, serialised=True)
              if any(lo <= (t - start) * 1e-9 <= hi for lo, hi in ((0.5, 1.5), (2.5, 3.0)))]
    # The same samples through the same code: the same bytes, only fewer of them.
    assert [(topic, t, bytes(raw)) for topic, t, raw in read_messages(part, serialised=True)] \
        == inside
    late = _cli('replay', bag, '--vehicle', PARAMS, '--model', model, '--out', tmp_path / 'x',
                '--start', '9.0')
    assert late.returncode == 2 and 'outside the bag, which spans 0 to' in late.stderr
    assert not (tmp_path / 'x').exists()


def test_fit_mlp_inputs_keeps_the_others_out_of_the_mlp_and_refuses_unknown_names(bag,
                                                                                  tmp_path):
    model = tmp_path / 'kinematic.pt'
    result = _cli('fit', bag, '--vehicle', PARAMS, '--model', model, '--mlp-inputs', 'alpha',
                  'airspeed', '--hidden', '4', '--ensemble', '1', '--epochs', '5', '--seed', '3')
    assert result.returncode == 0, result.stderr
    m = load_model(model)
    assert m.config.metadata['training']['mlp_inputs'] == ['alpha', 'airspeed']
    first = m.state_dict()['weights.0']                      # (K, width, n_in)
    seen = [m.input_names.index(n) for n in ('alpha', 'airspeed')]
    assert not first[:, :, [i for i in range(len(m.input_names)) if i not in seen]].any()
    result = _cli('fit', bag, '--vehicle', PARAMS, '--model', tmp_path / 'x.pt',
                  '--mlp-inputs', 'alpha', 'elevatr')
    assert result.returncode == 2 and "unknown input 'elevatr'" in result.stderr
    assert not (tmp_path / 'x.pt').exists()
