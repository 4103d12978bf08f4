"""Reading and writing rosbag2 (sqlite3 and mcap) with rosbags, no ROS install needed.

Every fault becomes a :class:`~aero_sysid.errors.BagError` whose message names the bag and the
problem. Writes are atomic: a bag is written into a hidden sibling directory and renamed into
place only when it is complete, so an interrupted write never leaves something that looks whole.
"""

from contextlib import contextmanager
import os
from pathlib import Path
import shutil
from typing import Any, Callable, Collection, Iterator, Mapping, Optional

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    Reader,
    ReaderError,
    StoragePlugin,
    Writer,
    WriterError,
)
from rosbags.typesys import get_typestore, Stores

from aero_sysid.errors import BagError
from aero_sysid.messages.arrays import ArraySerialiser, rosbags_types

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
# 'zstd': mcap chunk compression, which every mcap reader (rosbag2's plugin too) decodes itself.
COMPRESSIONS = ('none', 'zstd')


def _one_line(exc: BaseException) -> str:
    """An exception's text on one line (YAML and sqlite errors span several)."""
    return ' '.join(str(exc).split()) or type(exc).__name__


@contextmanager
def open_bag(path: 'str | Path', *, serialised: bool = False) -> Iterator[Any]:
    """Open a rosbag2 directory for reading; raises BagError naming the bag on any fault.

    The reader is a rosbags ``AnyReader`` (which deserialises), or with ``serialised`` the
    plain rosbag2 ``Reader``, which opens faster and hands out the stored CDR bytes only. Both
    have ``connections`` and ``messages(connections=...)``.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise BagError(f'{p}: not a rosbag2 (no metadata.yaml; was the recorder killed?)')
    try:
        reader = Reader(p) if serialised else AnyReader([p], default_typestore=TYPESTORE)
        reader.open()
    except (AnyReaderError, ReaderError, FileNotFoundError, OSError, ValueError, KeyError) as exc:
        raise BagError(f'{p}: cannot open bag ({_one_line(exc)})') from None
    except Exception as exc:  # noqa: BLE001 - storage libraries raise many types on damage
        raise BagError(f'{p}: cannot open bag ({type(exc).__name__}: {_one_line(exc)})') from None
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(path: 'str | Path') -> dict[str, str]:
    """Topic name → message type of every connection in the bag."""
    with open_bag(path, serialised=True) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


TopicChoice = Callable[[Mapping[str, str]], Collection[str]]


def read_messages(path: 'str | Path',
                  topics: 'Optional[Collection[str] | TopicChoice]' = None,
                  require: Collection[str] = (), *,
                  serialised: bool = False) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, message)`` in log-time order, deserialised.

    ``topics`` limits what is read (None: everything), or chooses it: called with the bag's
    topic → message type map before anything is read (it may raise BagError). Each topic in
    ``require`` must be present or BagError is raised before anything is yielded. A message that
    cannot be deserialised, or a storage that ends early (a truncated file), raises BagError
    naming the bag. ``serialised``: yield each message's CDR bytes as stored instead (the caller
    decodes them).
    """
    p = Path(path)
    with open_bag(p, serialised=serialised) as reader:
        present = {c.topic for c in reader.connections}
        missing = sorted(set(require) - present)
        if missing:
            raise BagError(f'{p}: required topic(s) missing: {", ".join(missing)}')
        if callable(topics):
            topics = topics({c.topic: c.msgtype for c in reader.connections})
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        try:
            for conn, log_time, raw in reader.messages(connections=conns):
                if serialised:
                    yield conn.topic, log_time, raw
                    continue
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:  # noqa: BLE001 - any decoding fault is a bag fault
                    raise BagError(f'{p}: cannot deserialise a {conn.msgtype} on {conn.topic} '
                                   f'at {log_time} ns ({_one_line(exc)})') from None
                yield conn.topic, log_time, msg
        except BagError:
            raise
        except (AnyReaderError, ReaderError, OSError, ValueError, KeyError, IndexError) as exc:
            raise BagError(f'{p}: bag is truncated or corrupt ({_one_line(exc)})') from None
        except Exception as exc:  # noqa: BLE001 - mcap/sqlite raise many types on damage
            raise BagError(f'{p}: bag is truncated or corrupt '
                           f'({type(exc).__name__}: {_one_line(exc)})') from None


class BagWriter:
    """Atomic rosbag2 writer: ``with BagWriter(out, 'mcap') as w: w.write(topic, t_ns, msg)``.

    The bag is written into ``.<name>.partial/<name>`` next to ``out`` and renamed to ``out``
    when the ``with`` block ends without an exception; on an exception the partial bag is
    removed. An existing ``out`` is refused unless ``overwrite`` is set. ``compression='zstd'``
    compresses the chunks of an mcap bag (sqlite3 has no such option).
    """

    def __init__(self, out: 'str | Path', storage: str = 'mcap', *,
                 overwrite: bool = False, compression: str = 'none') -> None:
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
        if self.out.exists() and not overwrite:
            raise BagError(f'{self.out}: output exists (use --overwrite to replace it)')
        self.storage = storage
        self._staging = self.out.with_name(f'.{self.out.name}.partial')
        self._partial = self._staging / self.out.name
        self._writer: Optional[Writer] = None
        self._connections: dict[str, Any] = {}

    def __enter__(self) -> 'BagWriter':
        if self._staging.exists():
            shutil.rmtree(self._staging)
        self._staging.mkdir(parents=True)
        try:
            self._writer = Writer(self._partial, version=9, storage_plugin=STORAGES[self.storage])
            if self.compression == 'zstd':
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f'{self.out}: cannot create bag ({exc})') from None
        return self

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialise ``msg`` (a rosbags typestore message) and append it on ``topic``."""
        self.write_serialised(topic, msg.__msgtype__, log_time_ns,
                              TYPESTORE.serialize_cdr(msg, msg.__msgtype__))

    def write_serialised(self, topic: str, msgtype: str, log_time_ns: int,
                         data: 'bytes | memoryview') -> None:
        """Append one message of ``msgtype`` already in its CDR bytes on ``topic``."""
        assert self._writer is not None, 'BagWriter used outside its with block'
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise BagError(f'{self.out}: {topic} is {conn.msgtype}, not {msgtype}')
        self._writer.write(conn, int(log_time_ns), data)

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
        if exc_type is None:
            if self.out.exists():
                shutil.rmtree(self.out)
            os.replace(self._partial, self.out)
        shutil.rmtree(self._staging, ignore_errors=True)


def array_serialiser(rows: tuple[str, ...],
                     cols: Optional[tuple[str, ...]] = None) -> ArraySerialiser:
    """CDR writer of the labelled Float64MultiArrays with these labels (1-D without ``cols``).

    The template is rosbags' serialisation, whose bytes a bag stores and a raw publisher sends
    as they are (rclpy's ``serialize_message`` may pad the end).
    """
    return ArraySerialiser(rows, cols, rosbags_types(TYPESTORE), _serialise_array)


def _serialise_array(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray'))
