"""Hostile and careless input to the command line and the core (issue 17).

Outputs are replaced only if this package wrote them, never the input; file reads are bounded;
a fit that would write an unloadable model writes nothing; stale temporaries are swept; a model
records its vehicle and a mismatch is said. The commands run in this process through
``cli.main`` (their exit status and stderr are the contract).
"""

from dataclasses import replace
import fcntl
import math
import os
from pathlib import Path
import threading
import time

import numpy as np
import pytest
import yaml

from aero_sysid import cli
from aero_sysid.atomic_file import atomic_write_bytes, STALE_TMP_AGE_S
from aero_sysid.errors import CheckpointError, ConfigError
from aero_sysid.identification.checkpoint import (
    load_model,
    MAX_MODEL_BYTES,
    save_model,
    vehicle_mismatch,
)
from aero_sysid.identification.model import AeroModel, Standardiser
from aero_sysid.messages.bagio import read_messages
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig
from aero_sysid.sampling.vehicle import Vehicle

from model_factories import fitted_model
from ros_helpers import REPO

PARAMS = REPO / 'config' / 'rpv.yaml'
FLIGHT = REPO / 'bags' / 'validation_noisy'
VEHICLE = load_vehicle(PARAMS)


@pytest.fixture(scope='module')
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model over the validation flight's inputs that records the shipped vehicle."""
    samples = sample_bag(FLIGHT, VEHICLE, SamplerConfig())
    path = tmp_path_factory.mktemp('model') / 'm.pt'
    save_model(fitted_model(samples.input_names, ('CL', 'CD', 'Cm'), samples.inputs)
               .with_metadata(vehicle=VEHICLE.to_parameters()), path)
    return path


def _run(capsys: pytest.CaptureFixture, *args: object) -> tuple[int, str]:
    code = cli.main([str(a) for a in args])
    return code, capsys.readouterr().err


def _one_line(err: str, text: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], lines
    assert 'Traceback' not in err


# --- class 1 and 8: replay never replaces what it did not write ---------------------------


def test_replay_overwrite_never_deletes_a_user_folder_or_the_input(model, tmp_path, capsys):
    folder = tmp_path / 'd'
    folder.mkdir()
    (folder / 'thesis.txt').write_text('x')
    replay = ['replay', FLIGHT, '--vehicle', PARAMS, '--model', model]
    code, err = _run(capsys, *replay, '--out', folder, '--overwrite')
    assert code == 2
    _one_line(err, 'refusing to replace it with --overwrite')
    assert (folder / 'thesis.txt').read_text() == 'x'
    before = {p.name: p.stat().st_size for p in FLIGHT.iterdir()}
    code, err = _run(capsys, *replay, '--out', FLIGHT, '--overwrite')
    assert code == 2
    _one_line(err, 'is (or is inside) the input')
    assert {p.name: p.stat().st_size for p in FLIGHT.iterdir()} == before


@pytest.mark.parametrize('what', ['symlink', 'file', 'cwd'])
def test_replay_refuses_an_unusable_output_before_the_work(model, tmp_path, capsys, monkeypatch,
                                                          what):
    target = tmp_path / 'out'
    if what == 'symlink':
        (tmp_path / 'elsewhere').mkdir()
        target.symlink_to(tmp_path / 'elsewhere')
    elif what == 'file':
        target.write_text('data')
    else:
        monkeypatch.chdir(tmp_path)
        target = Path('.')
    code, err = _run(capsys, 'replay', FLIGHT, '--vehicle', PARAMS, '--model', model,
                     '--out', target, '--overwrite')
    assert code == 2
    _one_line(err, {'symlink': 'is a symlink', 'file': 'is not a bag directory',
                    'cwd': 'not a usable output bag name'}[what])
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith('.partial')) == []


def test_replay_replaces_its_own_output_and_warns_about_another_vehicle(model, tmp_path, capsys):
    out = tmp_path / 'est'
    replay = ['replay', FLIGHT, '--vehicle', PARAMS, '--model', model, '--out', out]
    code, err = _run(capsys, *replay)
    assert code == 0 and err == ''
    n = sum(1 for t, _, _ in read_messages(out) if t == 'estimate_status')
    heavier = tmp_path / 'heavier.yaml'
    document = yaml.safe_load(PARAMS.read_text())
    document['/**']['ros__parameters']['vehicle']['mass'] = 30.0
    heavier.write_text(yaml.safe_dump(document))
    code, err = _run(capsys, 'replay', FLIGHT, '--vehicle', heavier, '--model', model,
                     '--out', out, '--overwrite')
    assert code == 0
    _one_line(err, 'was trained for another vehicle: mass 28.0 (trained) vs 30.0')
    assert sum(1 for t, _, _ in read_messages(out) if t == 'estimate_status') == n


# --- class 2: bounded reads ------------------------------------------------------------------


def _load_within(path: Path, seconds: float) -> BaseException:
    """What load_model raises on ``path``, asserting it returns within ``seconds``."""
    result: list[BaseException] = []

    def load() -> None:
        try:
            load_model(path)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            result.append(exc)
    thread = threading.Thread(target=load, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f'load_model({path}) blocked'
    return result[0]


def test_a_model_path_that_is_a_fifo_a_device_or_too_large_is_refused_unread(tmp_path):
    fifo = tmp_path / 'fifo'
    os.mkfifo(fifo)
    huge = tmp_path / 'huge.pt'
    with open(huge, 'wb') as f:
        f.truncate(MAX_MODEL_BYTES + 1)      # sparse: no disk used, nothing read
    for path, reason in ((fifo, 'not a regular file'), (Path('/dev/zero'), 'not a regular file'),
                         (huge, f'more than the limit of {MAX_MODEL_BYTES}')):
        exc = _load_within(path, 10.0)       # generous: only a blocked read takes longer
        assert isinstance(exc, CheckpointError) and reason in str(exc), exc


# --- class 5: absurd vehicles, unloadable models ------------------------------------------


@pytest.mark.parametrize('name, value, text', [
    ('mass', 1.0e300, 'vehicle.mass = 1e+300 is outside the physically sensible range '
                      '0.001..1e+07 kg'),
    ('wing_area', 1.0e-300, 'vehicle.wing_area = 1e-300 is outside the physically sensible '
                            'range 0.0001..10000 m²'),
    ('span', 5.0e3, 'range 0.001..1000 m'),
    ('iyy', 1.0e12, 'range 1e-09..1e+10 kg·m²'),
    ('air_density', 1.0e3, 'range 0..100 kg/m³'),
])
def test_absurd_vehicle_constants_are_refused_with_the_range(name, value, text):
    with pytest.raises(ConfigError, match=text.replace('+', r'\+').replace('.', r'\.')):
        Vehicle(**{**VEHICLE.to_parameters(), name: value})


def test_fit_with_an_absurd_vehicle_fails_and_keeps_the_model(model, tmp_path, capsys):
    out = tmp_path / 'm.pt'
    out.write_bytes(model.read_bytes())
    absurd = tmp_path / 'absurd.yaml'
    document = yaml.safe_load(PARAMS.read_text())
    document['/**']['ros__parameters']['vehicle'].update(wing_area=1.0e-300, mass=1.0e300)
    absurd.write_text(yaml.safe_dump(document))
    code, err = _run(capsys, 'fit', FLIGHT, '--vehicle', absurd, '--model', out, '--overwrite')
    assert code == 2
    _one_line(err, 'outside the physically sensible range')
    assert out.read_bytes() == model.read_bytes()


def test_a_model_load_model_would_refuse_is_never_written(model, tmp_path):
    # What extreme constants made fit train: an output scale that overflowed to infinity.
    good = load_model(model)
    bad = AeroModel(replace(good.config, output_scaler=Standardiser(
        np.zeros(3), np.array([math.inf, 1.0, 1.0]))), good.state_dict())
    out = tmp_path / 'm.pt'
    out.write_bytes(model.read_bytes())
    with pytest.raises(CheckpointError, match='scaler .*refusing to write an unloadable model'):
        save_model(bad, out)
    assert out.read_bytes() == model.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ['m.pt']


def test_no_writer_replaces_a_file_that_is_not_a_checkpoint(model, tmp_path, capsys):
    thesis = tmp_path / 'thesis.txt'
    thesis.write_text('x')
    code, err = _run(capsys, 'fit', FLIGHT, '--vehicle', PARAMS, '--model', thesis,
                     '--overwrite')
    assert code == 2
    _one_line(err, 'is not an aero_sysid.model checkpoint; refusing to replace it')
    with pytest.raises(CheckpointError, match='thesis.txt: is not an aero_sysid.model '
                       'checkpoint; refusing to replace it'):   # e.g. the trainer's checkpoint
        save_model(load_model(model), thesis)
    assert thesis.read_text() == 'x'
    save_model(load_model(model), tmp_path / 'm.pt')   # a checkpoint is replaced
    save_model(load_model(model), tmp_path / 'm.pt')


# --- class 12: stale temporaries, provenance -----------------------------------------------


def test_stale_temporaries_of_killed_writers_are_swept_and_nothing_else(tmp_path):
    old = time.time() - 2 * STALE_TMP_AGE_S
    stale = tmp_path / '.m.pt.abcd1234.tmp'      # what a SIGKILL mid-write leaves
    live = tmp_path / '.m.pt.live0000.tmp'       # a writer still holds its lock
    young = tmp_path / '.m.pt.young000.tmp'      # between creation and lock
    other = tmp_path / '.n.pt.abcd1234.tmp'      # another file's
    mine = tmp_path / '.m.pt.notes.tmp'          # not the temp-name pattern
    for p in (stale, live, young, other, mine):
        p.write_bytes(b'\0' * 100)
        if p is not young:
            os.utime(p, (old, old))
    with open(live, 'rb') as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        atomic_write_bytes(tmp_path / 'm.pt', b'model')
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ['m.pt', live.name, young.name, other.name, mine.name])


def test_vehicle_mismatch_names_each_differing_constant(model):
    m = load_model(model)
    assert vehicle_mismatch(m, VEHICLE.to_parameters()) is None
    other = {**VEHICLE.to_parameters(), 'span': 4.0, 'ixz': 0.0}
    text = vehicle_mismatch(m, other)
    assert text is not None and 'ixz 0.15 (trained) vs 0.0' in text and 'span 3.8' in text
    unrecorded = fitted_model(m.input_names, m.output_names, np.zeros((3, 5)) + [[0.1]])
    assert vehicle_mismatch(unrecorded, other) is None
