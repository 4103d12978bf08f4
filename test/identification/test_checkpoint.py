"""Checkpoints: bit-exact round trips, atomic writes, and refusal of every kind of bad file."""

import io
import json
import os
import pickle
import struct
import zipfile

import numpy as np
import pytest
import torch

from aero_sysid import atomic_file
from aero_sysid.errors import CheckpointError
from aero_sysid.identification.checkpoint import (
    load_model,
    model_from_bytes,
    model_to_bytes,
    save_model,
    state_digest,
)

from model_factories import inputs, random_model


@pytest.fixture(scope='module')
def model():
    return random_model((16, 8), 'tanh', 3, seed=11).with_version(7).with_metadata(note='x')


def _payload(data: bytes) -> dict:
    return torch.load(io.BytesIO(data), weights_only=True)


def _bytes(payload: dict) -> bytes:
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def test_round_trip_is_bit_exact(model, tmp_path):
    path = tmp_path / 'model.pt'
    save_model(model, path)
    loaded = load_model(path, input_names=model.input_names, output_names=model.output_names)
    x = inputs(200, seed=3)
    for a, b in zip(loaded.evaluate(x), model.evaluate(x)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(loaded.evaluate_one(x[0]), model.evaluate_one(x[0])):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.in_envelope(x), model.in_envelope(x))
    assert loaded.version == 7
    assert loaded.config.metadata['note'] == 'x'
    assert loaded.config.to_dict() == model.config.to_dict()


def test_bytes_round_trip(model):
    data = model_to_bytes(model)
    assert data == model_to_bytes(model)             # deterministic bytes
    loaded = model_from_bytes(data)
    np.testing.assert_array_equal(loaded.predict(inputs(10)), model.predict(inputs(10)))


def test_write_is_atomic_and_leaves_no_temporary(model, tmp_path, monkeypatch):
    path = tmp_path / 'model.pt'
    save_model(model, path)
    good = path.read_bytes()
    assert os.listdir(tmp_path) == ['model.pt']

    def broken_replace(src, dst):
        raise OSError('disk full')
    monkeypatch.setattr(atomic_file.os, 'replace', broken_replace)
    with pytest.raises(CheckpointError, match='cannot write.*disk full'):
        save_model(model.with_version(8), path)
    assert path.read_bytes() == good                 # the old checkpoint is untouched
    assert os.listdir(tmp_path) == ['model.pt']      # and the temporary is gone


def test_write_into_missing_folder_fails_cleanly(model, tmp_path):
    with pytest.raises(CheckpointError, match='cannot write'):
        save_model(model, tmp_path / 'nope' / 'model.pt')


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(CheckpointError, match='cannot read'):
        load_model(tmp_path / 'absent.pt')
    (tmp_path / 'empty.pt').write_bytes(b'')
    with pytest.raises(CheckpointError, match='empty.pt: empty'):
        load_model(tmp_path / 'empty.pt')


def test_truncated_file_is_refused(model, tmp_path):
    data = model_to_bytes(model)
    for cut in (len(data) // 2, len(data) - 10, 100):
        (tmp_path / 'cut.pt').write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match='truncated'):
            load_model(tmp_path / 'cut.pt')


def test_corrupt_member_data_is_refused(model):
    data = model_to_bytes(model)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        members = [i for i in archive.infolist() if i.file_size > 0]
    for info in members:
        # Local header: 30 bytes + name + extra field, then the stored data.
        name_len, extra_len = struct.unpack('<HH', data[info.header_offset + 26:
                                                        info.header_offset + 30])
        start = info.header_offset + 30 + name_len + extra_len
        bad = bytearray(data)
        bad[start + info.file_size // 2] ^= 0x5A
        with pytest.raises(CheckpointError, match='corrupt'):
            model_from_bytes(bytes(bad))


def test_a_flipped_byte_never_yields_a_different_model(model):
    """Anywhere in the file: refused, or (padding, timestamps) the very same model."""
    data = model_to_bytes(model)
    x = inputs(20)
    reference = model.evaluate(x)
    for pos in np.random.default_rng(0).integers(0, len(data), size=60):
        bad = bytearray(data)
        bad[pos] ^= 0xFF
        try:
            loaded = model_from_bytes(bytes(bad))
        except CheckpointError:
            continue
        for a, b in zip(loaded.evaluate(x), reference):
            np.testing.assert_array_equal(a, b)


class _Exploit:
    """Unpickling this would create the marker directory."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_raw_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / 'pwned'
    data = pickle.dumps({'format': 'aero_sysid.model', 'x': _Exploit(str(marker))})
    with pytest.raises(CheckpointError, match='refused without unpickling'):
        model_from_bytes(data)
    assert not marker.exists()


def test_pickled_object_inside_torch_archive_is_refused(model, tmp_path):
    marker = tmp_path / 'pwned'
    payload = _payload(model_to_bytes(model))
    payload['extra'] = _Exploit(str(marker))
    (tmp_path / 'evil.pt').write_bytes(_bytes(payload))
    with pytest.raises(CheckpointError, match='unsafe pickle payload'):
        load_model(tmp_path / 'evil.pt')
    assert not marker.exists()


def test_other_format_is_refused():
    with pytest.raises(CheckpointError, match='not an aero_sysid.model checkpoint'):
        model_from_bytes(_bytes({'weights': torch.zeros(3)}))


def test_other_architecture_is_refused(model):
    payload = _payload(model_to_bytes(model))
    config = json.loads(payload['config'])
    config['hidden'] = [16, 9]
    payload['config'] = json.dumps(config)
    with pytest.raises(CheckpointError, match='other architecture'):
        model_from_bytes(_bytes(payload))
    payload = _payload(model_to_bytes(model))
    payload['state']['weights.9'] = torch.zeros(1, dtype=torch.float64)
    with pytest.raises(CheckpointError, match='other architecture'):
        model_from_bytes(_bytes(payload))


def test_other_input_or_output_set_is_refused(model, tmp_path):
    path = tmp_path / 'model.pt'
    save_model(model, path)
    with pytest.raises(CheckpointError, match='inputs alpha, q_hat.*differ.*alpha, beta'):
        load_model(path, input_names=('alpha', 'beta', 'q_hat', 'airspeed', 'elevator'))
    with pytest.raises(CheckpointError, match='outputs CL, CD, Cm differ'):
        load_model(path, output_names=('CL', 'Cm', 'CD'))


def test_non_finite_weights_are_refused(model):
    payload = _payload(model_to_bytes(model))
    payload['state']['weights.1'][0, 0, 0] = float('nan')
    config = json.loads(payload['config'])
    config['state_sha256'] = state_digest(payload['state'])   # consistent, so NaN is the fault
    payload['config'] = json.dumps(config)
    with pytest.raises(CheckpointError, match="non-finite weights in 'weights.1'"):
        model_from_bytes(_bytes(payload))


def test_tampered_weights_fail_the_checksum(model):
    payload = _payload(model_to_bytes(model))
    payload['state']['biases.0'][0, 0] += 1e-9
    with pytest.raises(CheckpointError, match='checksum'):
        model_from_bytes(_bytes(payload))


def test_malformed_config_is_refused(model):
    payload = _payload(model_to_bytes(model))
    payload['config'] = '{"not": "a model"'
    with pytest.raises(CheckpointError, match='bad config'):
        model_from_bytes(_bytes(payload))
    payload['config'] = json.dumps({'state_sha256': 'x', 'input_names': ['alpha']})
    with pytest.raises(CheckpointError, match='no field'):
        model_from_bytes(_bytes(payload))
