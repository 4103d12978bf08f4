"""Model checkpoints: a safe, self-describing, atomically written file format.

A checkpoint is ``torch.save`` of a plain dict — ``format``, ``format_version``, ``config`` (the
:class:`~aero_sysid.identification.model.ModelConfig` as a JSON string, with a SHA-256 of the
weights) and ``state`` (a dict of float64 tensors) — read back with
``torch.load(weights_only=True)``, which never unpickles code. Before any weight is used, the
architecture the config declares is checked against the tensors, the input/output names against
what the caller expects, and every weight for finiteness; then the state dict is loaded into the
network with ``strict=True``. Every fault raises :class:`~aero_sysid.errors.CheckpointError` with
the reason. A checkpoint file is read only if it is a regular file of at most
:data:`MAX_MODEL_BYTES`, and a model is written only if it passes the same checks (so a written
checkpoint always loads). The config's metadata may record the ``vehicle`` constants the model was
trained for (:func:`vehicle_mismatch` compares them with the vehicle in use).
"""

import hashlib
import io
import json
import os
import pickle
from typing import Any, Mapping, Optional, Sequence, Union
import zipfile

import torch

from aero_sysid.atomic_file import atomic_write_bytes, read_regular_file
from aero_sysid.errors import CheckpointError
from aero_sysid.identification.model import AeroModel, ModelConfig, network_with_state

FORMAT = 'aero_sysid.model'
FORMAT_VERSION = 1
# Largest checkpoint file read (bytes): a 4x256 ensemble of 16 members is ~10 MB; the shipped
# models are ~1 MB. Anything larger is refused before it is read.
MAX_MODEL_BYTES = 64 * 2 ** 20
PathLike = Union[str, os.PathLike]


def state_digest(state: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the names, shapes and bytes of a state dict (stored in the config)."""
    h = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().contiguous()
        h.update(key.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def model_to_bytes(model: AeroModel) -> bytes:
    """The checkpoint of ``model`` as bytes (what :func:`save_model` writes)."""
    state = model.state_dict()
    config = model.config.to_dict()
    config['state_sha256'] = state_digest(state)
    payload = {'format': FORMAT, 'format_version': FORMAT_VERSION,
               'config': json.dumps(config, sort_keys=True), 'state': state}
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def save_model(model: AeroModel, path: PathLike) -> None:
    """Write ``model`` to the checkpoint file ``path`` atomically, if it would load again.

    Raises:
        CheckpointError: the model fails a check of :func:`load_model` (nothing is written);
            ``path`` exists but is not a checkpoint (never replaced); the folder does not exist
            or cannot be written.

    """
    if os.path.lexists(path) and not is_checkpoint(path):
        raise CheckpointError(f'{os.fspath(path)}: is not an {FORMAT} checkpoint; refusing to '
                              'replace it')
    data = model_to_bytes(model)
    try:
        _decode(data, f'{path} (not written)', None, None)
    except CheckpointError as exc:
        raise CheckpointError(f'{exc}; refusing to write an unloadable model') from None
    try:
        atomic_write_bytes(path, data)
    except OSError as exc:
        raise CheckpointError(f'cannot write model checkpoint {path}: {exc}') from exc


def load_model(path: PathLike, *, input_names: Optional[Sequence[str]] = None,
               output_names: Optional[Sequence[str]] = None) -> AeroModel:
    """Read a checkpoint file; optionally require these input and output names (in order).

    Raises:
        CheckpointError: missing, unreadable, truncated, corrupt, unsafe (pickled code), of
            another format, architecture or input/output set, or with non-finite weights.

    """
    return _decode(_read_file(path), str(path), input_names, output_names)


def model_names(path: PathLike) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The (input, output) names the checkpoint's model carries (:func:`load_model` errors)."""
    model = load_model(path)
    return model.input_names, model.output_names


def is_checkpoint(path: PathLike) -> bool:
    """Whether ``path`` is a file this package wrote (an ``aero_sysid.model`` checkpoint)."""
    try:
        payload = _read_payload(_read_file(path), CheckpointError)
    except CheckpointError:
        return False
    return isinstance(payload, dict) and payload.get('format') == FORMAT


def check_model_output(path: PathLike, overwrite: bool) -> None:
    """Refuse, before any work, a checkpoint output that cannot or must not be written.

    Raises:
        CheckpointError: ``path`` exists and ``overwrite`` is not set; it is a symlink, a
            folder or a file this package did not write (never replaced); its folder is
            missing or not writable.

    """
    p = os.fspath(path)
    parent = os.path.dirname(p) or '.'
    if not os.path.isdir(parent):
        raise CheckpointError(f'{p}: folder {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CheckpointError(f'{p}: folder {parent} is not writable')
    if os.path.islink(p):
        raise CheckpointError(f'{p}: is a symlink; refusing to replace it')
    if not os.path.lexists(p):
        return
    if not overwrite:
        raise CheckpointError(f'{p}: output exists (use --overwrite to replace it)')
    if not is_checkpoint(p):
        raise CheckpointError(f'{p}: is not an {FORMAT} checkpoint; refusing to replace it')


def vehicle_mismatch(model: AeroModel, vehicle: Mapping[str, float]) -> Optional[str]:
    """Why the vehicle constants ``model`` records differ from ``vehicle`` (None: they agree).

    ``vehicle`` is a ``vehicle`` block (``Vehicle.to_parameters()``); a model that records no
    vehicle (trained on-line, or before the constants were recorded) is not compared. Values
    agree within a relative 1e-9 (a YAML round trip of a float is exact; the margin only absorbs
    an int written as a float).
    """
    trained = model.config.metadata.get('vehicle')
    if not isinstance(trained, Mapping):
        return None
    differ = [f'{k} {trained.get(k)!r} (trained) vs {v!r}' for k, v in sorted(vehicle.items())
              if not isinstance(trained.get(k), (int, float))
              or abs(float(trained[k]) - float(v)) > 1e-9 * max(abs(float(v)), 1e-300)]
    if not differ:
        return None
    return f'model version {model.version} was trained for another vehicle: {"; ".join(differ)}'


def _read_file(path: PathLike) -> bytes:
    try:
        return read_regular_file(path, MAX_MODEL_BYTES)
    except OSError as exc:
        raise CheckpointError(f'cannot read model checkpoint {path}: {exc}') from exc


def model_from_bytes(data: bytes, *, input_names: Optional[Sequence[str]] = None,
                     output_names: Optional[Sequence[str]] = None,
                     source: str = 'model bytes') -> AeroModel:
    """Inverse of :func:`model_to_bytes`, with the checks of :func:`load_model`.

    Raises:
        CheckpointError: as :func:`load_model`; ``source`` names the data in the message.

    """
    return _decode(bytes(data), source, input_names, output_names)


def _decode(data: bytes, source: str, input_names: Optional[Sequence[str]],
            output_names: Optional[Sequence[str]]) -> AeroModel:
    def fail(reason: str) -> CheckpointError:
        return CheckpointError(f'model checkpoint {source}: {reason}')

    payload = _read_payload(data, fail)
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise fail(f'not an {FORMAT} checkpoint')
    if payload.get('format_version') != FORMAT_VERSION:
        raise fail(f'format version {payload.get("format_version")!r} is not {FORMAT_VERSION}')
    state, text = payload.get('state'), payload.get('config')
    if not isinstance(text, str) or not isinstance(state, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise fail('payload must hold a JSON config string and a dict of tensors')
    try:
        raw = json.loads(text)
        digest = raw.pop('state_sha256')
        config = ModelConfig.from_dict(raw)
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise fail(f'bad config: {exc}') from exc
    if input_names is not None and tuple(input_names) != config.input_names:
        raise fail(f'model inputs {", ".join(config.input_names)} differ from the expected '
                   f'{", ".join(input_names)}')
    if output_names is not None and tuple(output_names) != config.output_names:
        raise fail(f'model outputs {", ".join(config.output_names)} differ from the expected '
                   f'{", ".join(output_names)}')
    _check_architecture(config, state, fail)
    if state_digest(state) != digest:
        raise fail('corrupt: weights do not match their checksum')
    for key, t in state.items():
        if not bool(torch.isfinite(t).all()):
            raise fail(f'non-finite weights in {key!r}')
    try:
        network_with_state(config, state)             # load_state_dict(strict=True)
        return AeroModel(config, state)
    except (RuntimeError, ValueError) as exc:
        raise fail(f'weights do not fit the architecture: {exc}') from exc


def _read_payload(data: bytes, fail: Any) -> Any:
    if not data:
        raise fail('empty')
    if not data.startswith(b'PK\x03\x04'):
        # Not a zip archive: a raw pickle (legacy torch.save or hand-made) or anything else.
        # Refused without reading it, so no pickle opcode is ever interpreted.
        what = 'a raw pickle stream' if data[:1] == b'\x80' else 'not a zip archive'
        raise fail(f'unsafe or unknown payload ({what}); refused without unpickling')
    # Untrusted bytes: any failure of the archive parser means the file is damaged.
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            bad = archive.testzip()
    except zipfile.BadZipFile as exc:
        raise fail(f'truncated or damaged archive ({exc})') from exc
    except Exception as exc:  # noqa: BLE001 - zipfile raises many types on garbage
        raise fail(f'corrupt archive ({type(exc).__name__}: {exc})') from exc
    if bad is not None:
        raise fail(f'corrupt: archive member {bad} fails its CRC check')
    try:
        return torch.load(io.BytesIO(data), map_location='cpu', weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise fail(f'unsafe pickle payload refused ({first})') from exc
    except Exception as exc:  # noqa: BLE001 - torch's reader raises many types on garbage
        raise fail(f'corrupt: {type(exc).__name__}: {exc}') from exc


def _check_architecture(config: ModelConfig, state: dict[str, torch.Tensor], fail: Any) -> None:
    expected = config.state_shapes()
    if set(state) != set(expected):
        raise fail('other architecture: tensors '
                   f'{sorted(state)} where the config declares {sorted(expected)}')
    for key, shape in expected.items():
        got = tuple(state[key].shape)
        if got != shape:
            raise fail(f'other architecture: {key!r} has shape {got}, the config declares '
                       f'{shape} (hidden {config.hidden}, members {config.members})')
        if state[key].dtype != torch.float64:
            raise fail(f'{key!r} is {state[key].dtype}, expected float64')
