"""Atomic file writes and bounded reads.

A reader of an atomic write sees the old file or the complete new one, never a part. The
temporary of a writer killed mid-write (``.<name>.<8 random>.tmp`` next to the file) is swept by
the next write of the same file once no writer holds it (each writer keeps an exclusive
``flock`` on its temporary) and it is older than :data:`STALE_TMP_AGE_S`.
"""

import fcntl
import os
from pathlib import Path
import re
import stat
import tempfile
import time
from typing import Union

PathLike = Union[str, os.PathLike]
# A temporary younger than this (s) is never swept: it may be between creation and its lock.
STALE_TMP_AGE_S = 60.0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Files get the permissions open() would give them (mkstemp alone would make them 0600).
_FILE_MODE = 0o666 & ~_umask()


def read_regular_file(path: PathLike, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, refused if it is larger than ``max_bytes``.

    The file is opened without blocking (a FIFO or device never stalls the caller) and checked
    to be a regular file before anything is read; at most ``max_bytes + 1`` bytes are read, so
    a file that grows meanwhile cannot exhaust memory either.

    Raises:
        OSError: missing or unreadable, not a regular file, or larger than ``max_bytes``.

    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    with os.fdopen(fd, 'rb') as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f'{path}: not a regular file')
        if st.st_size > max_bytes:
            raise OSError(f'{path}: {st.st_size} bytes, more than the limit of {max_bytes}')
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise OSError(f'{path}: more than the limit of {max_bytes} bytes')
    return data


def sweep_stale_temporaries(path: PathLike) -> list[Path]:
    """Remove the leftover temporaries of writes of ``path`` that no writer holds any more.

    Only names of this module's pattern for ``path`` are considered, only regular files older
    than :data:`STALE_TMP_AGE_S` whose ``flock`` can be taken; returns the removed paths.
    """
    path = Path(path)
    pattern = re.compile(rf'\.{re.escape(path.name)}\.[A-Za-z0-9_]{{8}}\.tmp')
    removed: list[Path] = []
    try:
        names = os.listdir(path.parent)
    except OSError:
        return removed
    for name in names:
        if not pattern.fullmatch(name):
            continue
        tmp = path.parent / name
        try:
            fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or time.time() - st.st_mtime < STALE_TMP_AGE_S:
                continue
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # held by a live writer: skipped
            if os.stat(tmp, follow_symlinks=False).st_ino == st.st_ino:
                os.unlink(tmp)
                removed.append(tmp)
        except OSError:
            continue
        finally:
            os.close(fd)
    return removed


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically.

    The bytes go to a temporary file in the same folder, locked while it is written, which is
    flushed, fsync'ed and renamed over ``path`` (then the folder is fsync'ed). On failure the
    temporary is removed and ``path`` is untouched. Stale temporaries of ``path`` left by killed
    writers are swept first (:func:`sweep_stale_temporaries`).

    Raises:
        OSError: the folder does not exist or cannot be written.

    """
    path = Path(path)
    sweep_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix='.tmp')
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, 'wb') as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
            os.replace(tmp, path)     # still locked: a sweeper never takes a live temporary
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def atomic_write_text(path: PathLike, text: str) -> None:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    atomic_write_bytes(path, text.encode('utf-8'))
