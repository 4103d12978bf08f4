"""BagWriter never replaces what it did not write, never mixes two writers, never leaves parts.

Every case is one refusal (a BagError whose one-line message names the output) or one clean
result, checked on the files themselves.
"""

import os
from pathlib import Path
import resource
import signal
import subprocess
import sys

import pytest

from aero_sysid.errors import BagError
from aero_sysid.messages.bagio import BagWriter, read_messages, TYPESTORE

STRING = TYPESTORE.types['std_msgs/msg/String']


def _bag(path: Path, text: str, n: int = 3, **kwargs) -> Path:
    with BagWriter(path, 'mcap', **kwargs) as writer:
        for i in range(n):
            writer.write('chatter', i * 10**9, STRING(data=text))
    return path


def _texts(path: Path) -> list[str]:
    return [m.data for _, _, m in read_messages(path)]


def _tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in path.rglob('*') if p.is_file()}


def _no_partial(folder: Path) -> None:
    assert [p.name for p in folder.iterdir() if p.name.endswith('.partial')] == []


def test_overwrite_replaces_a_bag_it_wrote(tmp_path):
    out = _bag(tmp_path / 'out', 'old')
    _bag(out, 'new', n=2, overwrite=True)
    assert _texts(out) == ['new', 'new']
    _no_partial(tmp_path)


def test_overwrite_never_deletes_a_user_folder(tmp_path):
    folder = tmp_path / 'd'
    folder.mkdir()
    (folder / 'thesis.txt').write_text('x')
    with pytest.raises(BagError, match=r'd: is not a rosbag2 .*refusing to replace it'):
        BagWriter(folder, overwrite=True)
    # A bag with a file added is no longer only a bag either.
    bag = _bag(tmp_path / 'bag', 'mine')
    (bag / 'notes.txt').write_text('keep me')
    before = _tree(bag)
    with pytest.raises(BagError, match=r'holds more than a bag .*notes\.txt'):
        BagWriter(bag, overwrite=True)
    assert _tree(bag) == before
    assert (folder / 'thesis.txt').read_text() == 'x'


def test_overwrite_refuses_the_input_a_file_a_symlink_and_the_current_folder(tmp_path,
                                                                          monkeypatch):
    flight = _bag(tmp_path / 'flight', 'flight')
    with pytest.raises(BagError, match=r'is \(or is inside\) the input'):
        BagWriter(flight, overwrite=True, protect=[flight])
    with pytest.raises(BagError, match=r'is \(or is inside\) the input'):
        BagWriter(flight / 'sub', overwrite=True, protect=[flight])
    regular = tmp_path / 'file'
    regular.write_text('data')
    with pytest.raises(BagError, match='file: is not a bag directory; refusing'):
        BagWriter(regular, overwrite=True)
    link = tmp_path / 'link'
    link.symlink_to(flight)
    with pytest.raises(BagError, match='link: is a symlink; refusing to replace it'):
        BagWriter(link, overwrite=True)
    monkeypatch.chdir(flight)
    for name in ('.', str(flight)):
        with pytest.raises(BagError, match='not a usable output bag name'):
            BagWriter(name, overwrite=True)
    assert _texts(flight) == ['flight'] * 3 and regular.read_text() == 'data'


def test_a_read_only_or_missing_folder_is_refused_before_any_work(tmp_path):
    with pytest.raises(BagError, match=r'folder .*missing does not exist'):
        BagWriter(tmp_path / 'missing' / 'out')
    if os.access('/proc/self', os.W_OK):
        pytest.skip('/proc/self is writable here: no read-only folder to test with')
    with pytest.raises(BagError, match='folder /proc/self is not writable'):
        BagWriter('/proc/self/out')


def test_a_second_writer_of_the_same_output_is_refused_and_nothing_is_mixed(tmp_path):
    out = tmp_path / 'out'
    with BagWriter(out) as first:
        first.write('chatter', 0, STRING(data='first'))
        second = BagWriter(out, overwrite=True)
        with pytest.raises(BagError, match='another process is writing this bag'):
            with second:
                pass
        first.write('chatter', 1, STRING(data='first'))
    assert _texts(out) == ['first', 'first']
    _no_partial(tmp_path)


def test_a_failure_while_writing_keeps_the_old_output_and_removes_the_partial(tmp_path):
    out = _bag(tmp_path / 'out', 'old')
    before = _tree(out)
    with pytest.raises(RuntimeError, match='stop'):
        with BagWriter(out, overwrite=True) as writer:
            writer.write('chatter', 0, STRING(data='new'))
            raise RuntimeError('stop')
    assert _tree(out) == before
    _no_partial(tmp_path)


def test_a_killed_writers_partial_folder_is_cleared_by_the_next(tmp_path):
    staging = tmp_path / '.out.partial'
    (staging / 'out').mkdir(parents=True)
    (staging / 'out' / 'out_0.mcap').write_bytes(b'\0' * 1000)
    (staging / '.aero_sysid.lock').write_bytes(b'')   # unlocked: its writer is gone
    _bag(tmp_path / 'out', 'new')
    assert _texts(tmp_path / 'out') == ['new'] * 3
    assert not staging.exists()


_FILL = """
import sys
from aero_sysid.messages.bagio import BagWriter, TYPESTORE
from aero_sysid.errors import BagError
msg = TYPESTORE.types['std_msgs/msg/String'](data='x' * 10000)
try:
    with BagWriter(sys.argv[1], sys.argv[2], overwrite=True) as w:
        for i in range(1000):
            w.write('chatter', i, msg)
except BagError as exc:
    print(exc, file=sys.stderr)
    sys.exit(2)
"""


def _limit_file_size() -> None:
    """A full disk, as the writer sees it: writes past 200 kB fail with EFBIG."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_full_disk_is_one_line_keeps_the_old_output_and_leaves_no_partial(tmp_path, storage):
    out = _bag(tmp_path / 'out', 'old')
    before = _tree(out)
    result = subprocess.run([sys.executable, '-c', _FILL, str(out), storage],
                            capture_output=True, text=True, timeout=120,
                            preexec_fn=_limit_file_size)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{out}: cannot'), lines
    assert _tree(out) == before
    _no_partial(tmp_path)
