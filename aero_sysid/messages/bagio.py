"""Reading and writing rosbag2 (sqlite3 and mcap) with rosbags, no ROS install needed.

Every fault becomes a :class:`~aero_sysid.errors.BagError` whose message names the bag and the
problem. Writes are atomic: a bag is written into a hidden sibling directory and renamed into
place only when it is complete, so an interrupted write never leaves something that looks whole.
"""

from contextlib import contextmanager
import fcntl
import os
from pathlib import Path
import shutil
import sqlite3
from typing import Any, Callable, Collection, Iterator, Mapping, Optional

from rosbags.interfaces import Connection, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    Reader,
    ReaderError,
    storage_mcap,
    StoragePlugin,
    Writer,
    WriterError,
)
from rosbags.rosbag2.reader import DirectoryReader
from rosbags.typesys import (
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
    Stores,
    TypesysError,
)
from rosbags.typesys.store import Typestore
import yaml

from aero_sysid.atomic_file import read_regular_file
from aero_sysid.errors import BagError
from aero_sysid.messages.arrays import ArraySerialiser, rosbags_types

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
# 'zstd': mcap chunk compression, which every mcap reader (rosbag2's plugin too) decodes itself.
COMPRESSIONS = ('none', 'zstd')


def _one_line(exc: BaseException) -> str:
    """An exception's text on one line (YAML and sqlite errors span several)."""
    return ' '.join(str(exc).split()) or type(exc).__name__


def _schema_definition(schema: Any) -> MessageDefinition:
    """An mcap schema's definition as rosbags reads it; unknown encodings read as none.

    rosbag2 writes the schema encoding 'unknown' when it had no definition of a type (and may
    write encodings rosbags lacks); rosbags 0.11 raises KeyError for the whole file then. Such
    a type is decoded from the typestore, or refused by the one reader that needs it.
    """
    if schema is not None and schema.encoding not in _MCAP_ENCODINGS:
        return MessageDefinition(MessageDefinitionFormat.NONE, '')
    return _rosbags_schema_definition(schema)


_MCAP_ENCODINGS = ('ros2msg', 'ros2idl', 'omgidl', '')
_rosbags_schema_definition = storage_mcap.get_msgdef
storage_mcap.get_msgdef = _schema_definition


@contextmanager
def open_bag(path: 'str | Path') -> Iterator[Reader]:
    """Open a rosbag2 directory (or a single .mcap/.db3 file); BagError naming it on any fault.

    The reader is rosbags' plain rosbag2 ``Reader``: ``connections`` (topic, msgtype, msgcount:
    metadata.yaml's count), ``messages(connections=...)`` (stored CDR bytes), start/end times.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise BagError(f'{p}: not a rosbag2 (no metadata.yaml; was the recorder killed? '
                       f'`ros2 bag reindex` writes one)')
    try:
        reader = Reader(p)
        reader.open()
    except KeyError as exc:   # sqlite3: rosbags 0.11 reads no definition encoding but its two
        raise BagError(f'{p}: cannot open bag (message definition encoding {exc} is not read '
                       f'by rosbags in sqlite3; `ros2 bag convert` it to mcap)') from None
    except (ReaderError, FileNotFoundError, OSError, ValueError) as exc:
        raise BagError(f'{p}: cannot open bag ({_one_line(exc)})') from None
    except Exception as exc:  # noqa: BLE001 - storage libraries raise many types on damage
        raise BagError(f'{p}: cannot open bag ({type(exc).__name__}: {_one_line(exc)})') from None
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(path: 'str | Path') -> dict[str, str]:
    """Topic name → message type of every connection in the bag."""
    with open_bag(path) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


TopicChoice = Callable[[Mapping[str, str]], Collection[str]]


def read_messages(path: 'str | Path',
                  topics: 'Optional[Collection[str] | TopicChoice]' = None,
                  require: Collection[str] = (), *,
                  serialised: bool = False) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, message)`` in log-time order, deserialised.

    ``topics`` limits what is read (None: everything), or chooses it: called with the bag's
    topic → message type map before anything is read (it may raise BagError). Only the chosen
    topics are read and decoded: another topic's type or definition never matters. Each topic in
    ``require`` must be present or BagError is raised before anything is yielded. A message that
    cannot be deserialised, a storage that ends early (a truncated file), or a topic whose
    messages read differ in number from metadata.yaml's count raises BagError naming the bag
    (the count check runs when the messages are exhausted). ``serialised``: yield each
    message's CDR bytes as stored instead (the caller decodes them).

    Messages are matched to metadata.yaml's topics by name and type, not by QoS: rosbag2's
    metadata QoS may differ from the storage's (rosbags would then read nothing). A type the
    Jazzy typestore lacks is decoded from the bag's own definition.
    """
    p = Path(path)
    with open_bag(p) as reader:
        present = {c.topic for c in reader.connections}
        missing = sorted(set(require) - present)
        if missing:
            raise BagError(f'{p}: required topic(s) missing: {", ".join(missing)}')
        if callable(topics):
            topics = topics({c.topic: c.msgtype for c in reader.connections})
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        typestore = None if serialised else _typestore_for(p, conns)
        counts = {(c.topic, c.msgtype): 0 for c in conns}
        try:
            for conn, log_time, raw in _stored_messages(reader, conns):
                counts[conn.topic, conn.msgtype] += 1
                if typestore is None:
                    yield conn.topic, log_time, raw
                    continue
                try:
                    msg = typestore.deserialize_cdr(raw, conn.msgtype)
                except Exception as exc:  # noqa: BLE001 - any decoding fault is a bag fault
                    raise BagError(f'{p}: cannot deserialise a {conn.msgtype} on {conn.topic} '
                                   f'at {log_time} ns ({_one_line(exc)})') from None
                yield conn.topic, log_time, msg
        except BagError:
            raise
        except (ReaderError, OSError, ValueError, KeyError, IndexError) as exc:
            raise BagError(f'{p}: bag is truncated or corrupt ({_one_line(exc)})') from None
        except Exception as exc:  # noqa: BLE001 - mcap/sqlite raise many types on damage
            raise BagError(f'{p}: bag is truncated or corrupt '
                           f'({type(exc).__name__}: {_one_line(exc)})') from None
        if isinstance(reader.storage, DirectoryReader):
            _check_counts(p, conns, counts)


def _stored_messages(reader: Reader, conns: list[Connection]
                     ) -> Iterator[tuple[Connection, int, bytes]]:
    """``reader.messages`` of ``conns``, with each storage's topics matched by name and type.

    rosbags pairs metadata.yaml's topics with the storage's by name, type and QoS; the QoS
    rosbag2 writes in the two places can differ (its own test bags), and then nothing would be
    read. Each metadata connection is offered once per storage QoS seen for its topic, and the
    messages are handed out under the metadata connection.
    """
    storage = reader.storage
    if not isinstance(storage, DirectoryReader):
        yield from reader.messages(connections=conns)
        return
    by_key = {(c.topic, c.msgtype): c for c in conns}
    offered: list[Connection] = []
    for part in storage.storages:
        for stored in part.connections:
            conn = by_key.get((stored.topic, stored.msgtype))
            if conn is not None:
                variant = conn._replace(ext=stored.ext, digest='')
                if variant not in offered:
                    offered.append(variant)
    for conn, log_time, raw in reader.messages(connections=offered):
        yield by_key[conn.topic, conn.msgtype], log_time, raw


def _check_counts(path: Path, conns: list[Connection],
                  counts: Mapping[tuple[str, str], int]) -> None:
    """BagError naming each topic whose messages read differ from metadata.yaml's count."""
    short = [f'{c.topic} {counts[c.topic, c.msgtype]} of {c.msgcount}' for c in conns
             if counts[c.topic, c.msgtype] < c.msgcount]
    if short:
        raise BagError(f'{path}: bag is truncated or corrupt (messages read fall short of '
                       f'metadata.yaml: {", ".join(short)})')
    extra = [f'{c.topic} {counts[c.topic, c.msgtype]} for {c.msgcount}' for c in conns
             if counts[c.topic, c.msgtype] > c.msgcount]
    if extra:
        raise BagError(f'{path}: metadata.yaml is stale (messages read exceed its counts: '
                       f'{", ".join(extra)}; `ros2 bag reindex` rewrites it)')


def _typestore_for(path: Path, conns: list[Connection]) -> Typestore:
    """The Jazzy typestore, plus the bag's own definitions of types it lacks (for ``conns``)."""
    unknown = [c for c in conns if c.msgtype not in TYPESTORE.fielddefs]
    if not unknown:
        return TYPESTORE
    types: dict[str, Any] = {}
    for conn in unknown:
        if conn.msgdef.format == MessageDefinitionFormat.NONE:
            raise BagError(f'{path}: cannot decode {conn.topic}: type {conn.msgtype} is not in '
                           f'the ROS 2 Jazzy types and the bag has no definition of it')
        try:
            types.update(_parse_definition(conn.msgdef, conn.msgtype))
        except (TypesysError, ValueError, AssertionError) as exc:
            raise BagError(f'{path}: cannot parse the definition of {conn.msgtype} in the bag on '
                           f'{conn.topic} ({_one_line(exc)[:100]})') from None
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register({name: fields for name, fields in types.items()
                    if name not in TYPESTORE.fielddefs})
    return store


def _parse_definition(msgdef: MessageDefinition, msgtype: str) -> dict[str, Any]:
    """The types of a stored definition: ros2msg text, or ros2idl (possibly several files)."""
    if msgdef.format == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(msgdef.data, msgtype))
    sep = '=' * 80 + '\n'
    parts = msgdef.data.split(sep)[1:] if msgdef.data.startswith(f'{sep}IDL: ') \
        else [f'IDL: {msgtype}\n{msgdef.data}']
    types: dict[str, Any] = {}
    for part in parts:
        types.update(get_types_from_idl(part.split('\n', 1)[1]))
    return types


class BagWriter:
    """Atomic, exclusive rosbag2 writer: ``with BagWriter(out, 'mcap') as w: w.write(...)``.

    The bag is written into ``.<name>.partial/<name>`` next to ``out``; the ``.partial`` folder
    is claimed with an exclusive ``flock``, so a second writer of the same ``out`` is refused at
    once (a stale folder of a killed writer is cleared and reused). When the ``with`` block ends
    without an exception the bag is renamed to ``out``; on an exception, or when finishing it
    fails, the partial bag is removed and an existing ``out`` is left as it was. An existing
    ``out`` is refused unless ``overwrite`` is set, and even then replaced only if it is a bag:
    a directory of exactly ``metadata.yaml`` and the storage files it lists (a user's folder, a
    file, a symlink, the current folder or a path in ``protect``, e.g. the input bag, never).
    What can be checked — the output folder exists and is writable, ``out`` may be replaced —
    is checked here, before any work. ``compression='zstd'`` compresses the chunks of an mcap
    bag (sqlite3 has no such option). Every fault is a one-line BagError naming ``out``.
    """

    LOCK = '.aero_sysid.lock'      # inside the .partial folder
    OLD = '.aero_sysid.replaced'   # the previous bag, between the two renames

    def __init__(self, out: 'str | Path', storage: str = 'mcap', *,
                 overwrite: bool = False, compression: str = 'none',
                 protect: Collection['str | Path'] = ()) -> None:
        if storage not in STORAGES:
            raise BagError(f'{out}: unknown storage {storage!r} '
                           f'(choose from {", ".join(STORAGES)})')
        if compression not in COMPRESSIONS:
            raise BagError(f'{out}: unknown compression {compression!r} '
                           f'(choose from {", ".join(COMPRESSIONS)})')
        if compression != 'none' and storage != 'mcap':
            raise BagError(f'{out}: {compression} compression needs the mcap storage')
        self.compression = compression
        self.out = Path(out)
        self.storage = storage
        check_output(self.out, overwrite=overwrite, protect=protect)
        self._staging = self.out.with_name(f'.{self.out.name}.partial')
        self._partial = self._staging / self.out.name
        self._lock_fd: Optional[int] = None
        self._writer: Optional[Writer] = None
        self._connections: dict[str, Any] = {}

    def __enter__(self) -> 'BagWriter':
        self._lock_fd = _claim(self._staging, self.LOCK, self.out)
        try:
            for entry in os.listdir(self._staging):      # what a killed writer left
                if entry != self.LOCK:
                    _remove(self._staging / entry)
            self._writer = Writer(self._partial, version=9, storage_plugin=STORAGES[self.storage])
            if self.compression == 'zstd':
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except (WriterError, OSError) as exc:
            self._writer = None
            self._release()
            raise BagError(f'{self.out}: cannot create bag ({_one_line(exc)})') from None
        return self

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialise ``msg`` (a rosbags typestore message) and append it on ``topic``."""
        self.write_serialised(topic, msg.__msgtype__, log_time_ns,
                              TYPESTORE.serialize_cdr(msg, msg.__msgtype__))

    def write_serialised(self, topic: str, msgtype: str, log_time_ns: int,
                         data: 'bytes | memoryview') -> None:
        """Append one message of ``msgtype`` already in its CDR bytes on ``topic``."""
        assert self._writer is not None, 'BagWriter used outside its with block'
        try:
            conn = self._connections.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                self._connections[topic] = conn
            elif conn.msgtype != msgtype:
                raise BagError(f'{self.out}: {topic} is {conn.msgtype}, not {msgtype}')
            self._writer.write(conn, int(log_time_ns), data)
        except (OSError, sqlite3.Error) as exc:
            raise BagError(f'{self.out}: cannot write bag ({_one_line(exc)})') from None

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        writer, self._writer = self._writer, None
        try:
            if writer is not None:
                try:
                    writer.close()
                except (OSError, sqlite3.Error, WriterError) as err:
                    if exc_type is None:
                        raise BagError(f'{self.out}: cannot finish bag ({_one_line(err)})'
                                       ) from None
            if exc_type is None:
                self._replace()
        finally:
            self._release()

    def _replace(self) -> None:
        """Rename the finished bag to ``out``; a previous bag is removed only once it is."""
        old = self._staging / self.OLD
        try:
            if self.out.exists() or self.out.is_symlink():
                reason = _not_a_bag(self.out)   # again: it may have changed since __init__
                if reason:
                    raise BagError(f'{self.out}: {reason}; refusing to replace it')
                os.rename(self.out, old)
            try:
                os.rename(self._partial, self.out)
            except OSError:
                if old.exists():
                    os.rename(old, self.out)
                raise
        except OSError as exc:
            raise BagError(f'{self.out}: cannot finish bag ({_one_line(exc)})') from None

    def _release(self) -> None:
        """Remove the ``.partial`` folder (and anything in it) and drop its lock."""
        fd, self._lock_fd = self._lock_fd, None
        if fd is None:
            return
        try:
            for entry in os.listdir(self._staging):
                if entry != self.LOCK:
                    _remove(self._staging / entry)
            os.unlink(self._staging / self.LOCK)
            os.rmdir(self._staging)
        except OSError:
            pass    # the next writer of this output clears what is left
        finally:
            os.close(fd)


def check_output(out: 'str | Path', *, overwrite: bool = False,
                 protect: Collection['str | Path'] = ()) -> None:
    """Refuse an output bag that cannot be written or must not be replaced (see BagWriter).

    Raises:
        BagError: one line naming ``out`` and the reason.

    """
    out = Path(out)
    if out.name in ('', '.', '..', BagWriter.LOCK, BagWriter.OLD) or out.resolve() == Path.cwd():
        raise BagError(f'{out}: not a usable output bag name')
    for p in map(Path, protect):
        if out.resolve() == p.resolve() or p.resolve() in out.resolve().parents:
            raise BagError(f'{out}: is (or is inside) the input {p}; choose another --out')
    parent = out.parent
    if not parent.is_dir():
        raise BagError(f'{out}: folder {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BagError(f'{out}: folder {parent} is not writable')
    if out.is_symlink():
        raise BagError(f'{out}: is a symlink; refusing to replace it')
    if not out.exists():
        return
    if not overwrite:
        raise BagError(f'{out}: output exists (use --overwrite to replace it)')
    reason = _not_a_bag(out)
    if reason:
        raise BagError(f'{out}: {reason}; refusing to replace it with --overwrite')


def _not_a_bag(path: Path) -> str:
    """Why ``path`` is not a bag this writer may replace ('' if it is one)."""
    if path.is_symlink():
        return 'is a symlink'
    if not path.is_dir():
        return 'is not a bag directory'
    try:
        info = yaml.safe_load(read_regular_file(path / 'metadata.yaml', 2 ** 20))
        files = info['rosbag2_bagfile_information']['relative_file_paths']
        expected = {'metadata.yaml', *files}
        present = set(os.listdir(path))
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        return f'is not a rosbag2 ({_one_line(exc)})'
    if not all(isinstance(f, str) and '/' not in f for f in files) or present != expected:
        extra = ', '.join(sorted(present - expected)) or 'none'
        return f'holds more than a bag (files besides metadata.yaml and its storage: {extra})'
    return ''


def _claim(staging: Path, lock_name: str, out: Path) -> int:
    """Create or take over ``staging`` and lock it; BagError if another writer holds it."""
    for _ in range(5):
        if staging.is_symlink() or (staging.exists() and not staging.is_dir()):
            raise BagError(f'{out}: {staging} is in the way (not a folder this writer made)')
        try:
            staging.mkdir(exist_ok=True)
            fd = os.open(staging / lock_name, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except FileNotFoundError:
            continue                    # another writer removed it just now: try again
        except OSError as exc:
            raise BagError(f'{out}: cannot create bag ({_one_line(exc)})') from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise BagError(f'{out}: another process is writing this bag ({staging} is locked)'
                           ) from None
        try:
            if os.stat(staging / lock_name).st_ino == os.fstat(fd).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)                    # the lock file was replaced meanwhile: try again
    raise BagError(f'{out}: cannot claim {staging} (another writer keeps replacing it)')


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def array_serialiser(rows: tuple[str, ...],
                     cols: Optional[tuple[str, ...]] = None) -> ArraySerialiser:
    """CDR writer of the labelled Float64MultiArrays with these labels (1-D without ``cols``).

    The template is rosbags' serialisation, whose bytes a bag stores and a raw publisher sends
    as they are (rclpy's ``serialize_message`` may pad the end).
    """
    return ArraySerialiser(rows, cols, rosbags_types(TYPESTORE), _serialise_array)


def _serialise_array(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray'))
