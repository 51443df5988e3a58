"""Files a component may trust (plem_runtime/trusted_files.py): regular files of a bounded
size, and files only this user can have written (issue 28, items 2 and 7)."""

import errno
import os
import signal
import socket

import pytest

from plem_runtime.trusted_files import (UntrustedFile, read_private, read_regular,
                                        untrusted_folder)

NOBODY = 65534


@pytest.fixture(autouse=True)
def no_hang():
    """A read that blocks (a FIFO opened for reading) fails the test instead of hanging."""
    def on_alarm(signum, frame):
        raise TimeoutError("still reading after 20 s")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture
def private(tmp_path):
    folder = tmp_path / "private"
    folder.mkdir(mode=0o700)
    return folder


def test_a_regular_file_is_read_up_to_its_cap(private):
    (private / "m.stl").write_bytes(b"x" * 100)
    assert read_regular(private / "m.stl", 100) == b"x" * 100
    with pytest.raises(UntrustedFile, match="more than"):
        read_regular(private / "m.stl", 99)


@pytest.mark.parametrize("kind", ["/dev/zero", "FIFO", "socket", "folder"])
def test_anything_but_a_regular_file_is_refused_before_a_byte_is_read(private, kind):
    path = private / "m.stl"
    if kind == "/dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "FIFO":
        os.mkfifo(path)
    elif kind == "socket":
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(path))
    else:
        path.mkdir()
    with pytest.raises(OSError) as err:
        read_regular(path, 1 << 20)
    if kind == "socket":  # open() itself refuses it (ENXIO)
        assert err.value.errno == errno.ENXIO
    else:
        assert isinstance(err.value, UntrustedFile) and "not a regular file" in str(err.value)


def test_a_private_folder_is_trusted(private):
    assert untrusted_folder(private) is None
    (private / "cache.json").write_text("{}")
    assert read_private(private / "cache.json", 100) == b"{}"


@pytest.mark.parametrize("case, why", [
    ("folder writable by the group", "writable by group or others"),
    ("folder of another user", "owned by uid 65534"),
    ("parent others may write, not sticky", "writable by group or others"),
    ("parent of another user", "owned by uid 65534"),
])
def test_a_folder_someone_else_can_change_is_not_private(tmp_path, case, why):
    parent = tmp_path / "parent"
    folder = parent / "launch"
    folder.mkdir(parents=True, mode=0o700)
    if case == "folder writable by the group":
        os.chmod(folder, 0o770)
    elif case == "folder of another user":
        os.chown(folder, NOBODY, NOBODY)
    elif case == "parent others may write, not sticky":
        os.chmod(parent, 0o777)
    else:
        os.chown(parent, NOBODY, NOBODY)
    (folder / "cache.json").write_text("{}")
    assert why in (untrusted_folder(folder) or "")
    with pytest.raises(UntrustedFile, match=why):
        read_private(folder / "cache.json", 100)


def test_a_sticky_root_owned_parent_as_tmp_is_fine(tmp_path):
    sticky = tmp_path / "tmp"
    sticky.mkdir()
    os.chmod(sticky, 0o1777)
    (sticky / "launch").mkdir(mode=0o700)
    assert untrusted_folder(sticky / "launch") is None


def test_a_link_to_a_private_folder_is_judged_by_where_it_leads(tmp_path, private):
    (tmp_path / "link").symlink_to(private)
    assert untrusted_folder(tmp_path / "link") is None
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    os.chmod(shared, 0o777)
    (tmp_path / "link2").symlink_to(shared)
    assert "writable by group or others" in untrusted_folder(tmp_path / "link2")


@pytest.mark.parametrize("case, why", [
    ("file of another user", "owned by uid 65534"),
    ("file others may write", "writable by group or others"),
    ("a link to a file of this user", "symbolic link"),
    ("a FIFO", "not a regular file"),
    ("too large", "more than"),
])
def test_a_file_in_a_private_folder_that_someone_else_could_have_written_is_refused(
        private, tmp_path, case, why):
    path = private / "cache.json"
    if case == "a link to a file of this user":
        other = tmp_path / "other"
        other.mkdir(mode=0o700)
        (other / "target.json").write_text("{}")
        path.symlink_to(other / "target.json")
    elif case == "a FIFO":
        os.mkfifo(path)
    else:
        path.write_text("{}" if case != "too large" else "[" * 200)
        if case == "file of another user":
            os.chown(path, NOBODY, NOBODY)
        elif case == "file others may write":
            os.chmod(path, 0o666)
    with pytest.raises(UntrustedFile, match=why):
        read_private(path, 100)


def test_a_link_swapped_after_the_folder_check_is_never_followed(tmp_path, monkeypatch):
    """review23: read_private resolved the folder twice, once to check it and once to open
    the file, so a link of another user's (in the shared launch root) could point at a
    private folder for the check and at the other user's folder for the open. There a file
    of this user's inode (a hard link, where fs.protected_hardlinks is off) was read as a
    cache this user wrote. What is opened is what was checked."""
    import plem_runtime.trusted_files as tf

    ours = tmp_path / "ours"
    ours.mkdir(mode=0o700)
    (ours / "cache.json").write_bytes(b"ours")
    os.chmod(ours / "cache.json", 0o600)
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o777)
    (theirs / "cache.json").write_bytes(b"planted")  # this user's inode, their folder
    os.chmod(theirs / "cache.json", 0o600)
    os.chown(theirs, NOBODY, NOBODY)
    root = tmp_path / "root"
    root.mkdir(mode=0o1777)
    link = root / "wim_launch_9"
    link.symlink_to(ours)
    os.lchown(link, NOBODY, NOBODY)
    real = tf.untrusted_folder

    def check_then_swap(folder):
        problem = real(folder)
        swap = root / ".swap"
        swap.symlink_to(theirs)
        os.replace(swap, link)  # theirs to swap: the link is theirs
        return problem

    monkeypatch.setattr(tf, "untrusted_folder", check_then_swap)
    try:
        data = read_private(link / "cache.json", 1024)
    except UntrustedFile:
        data = None
    assert data != b"planted"
