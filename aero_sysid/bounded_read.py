"""Reading a user's file with a bound: regular files only, at most a stated number of bytes.

A FIFO, a device (``/dev/zero``) or a directory is refused before it is opened for reading, so a
read never blocks or grows without end; the size is checked on the open descriptor, so a file
swapped after the check is caught too.
"""

import os
from pathlib import Path
import stat

from aero_sysid.errors import AeroSysidError


def read_bounded(path: 'str | Path', limit: int, what: str,
                 error: type[AeroSysidError] = AeroSysidError) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` bytes.

    ``what`` names the file's role in messages (e.g. 'parameter file').

    Raises:
        error: the file is missing, not a regular file, larger than ``limit`` or unreadable;
            the message names the file.
    """
    p = Path(path)
    try:
        info = os.stat(p)
        if not stat.S_ISREG(info.st_mode):
            raise error(f'{p}: not a regular file (a {what} must be one)')
        fd = os.open(p, os.O_RDONLY | getattr(os, 'O_NONBLOCK', 0))
    except FileNotFoundError:
        raise error(f'{p}: {what} not found') from None
    except OSError as exc:
        raise error(f'{p}: cannot read {what} ({exc.strerror})') from None
    with os.fdopen(fd, 'rb') as f:
        size = os.fstat(f.fileno()).st_size
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode) or size > limit:
            raise error(f'{p}: {what} of {size} bytes is larger than the {limit}-byte limit')
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise error(f'{p}: cannot read {what} ({exc.strerror})') from None
    if len(data) > limit:
        raise error(f'{p}: {what} grew past the {limit}-byte limit while being read')
    return data
