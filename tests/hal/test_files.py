"""hal.files: directories checked on the way, links never followed at our names, one bounded
reader. The tests that plant another user's links and files need root (``chown``)."""

from __future__ import annotations

import errno
import os
import stat
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal import files
from hal.files import FileRefused, UnsafePath

ROOT = os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="plants other users' files with chown")
OTHER = 4242  # a uid that is not ours
CASES = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def snapshot(*roots: str | os.PathLike[str], skip: str | os.PathLike[str] = "") -> dict:
    """Every entry under ``roots`` (not under ``skip``): inode, type, size, mtime, link target."""
    out = {}
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            if skip and os.path.commonpath([dirpath, skip]) == os.fspath(skip):
                dirnames[:] = []
                continue
            for n in dirnames + filenames:
                p = os.path.join(dirpath, n)
                s = os.lstat(p)
                target = os.readlink(p) if stat.S_ISLNK(s.st_mode) else None
                out[p] = (s.st_ino, stat.S_IFMT(s.st_mode), s.st_size, s.st_mtime_ns, target)
    return out


# --- the bounded reader ---------------------------------------------------------------------
def test_a_regular_file_is_read_whole(tmp_path):
    p = tmp_path / "a.txt"
    p.write_bytes(b"x" * 1000)
    assert files.read_regular(p, 1000) == b"x" * 1000


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: None, "no such file"),
        (lambda p: p.mkdir(), r"not a regular file \(a directory\)"),
        (lambda p: os.mkfifo(p), r"not a regular file \(a FIFO, socket or device\)"),
        (lambda p: p.write_bytes(b"y" * 101), "101 bytes, more than the 100 read at once"),
    ],
)
def test_what_is_not_a_small_regular_file_is_refused_naming_it(tmp_path, make, message):
    p = tmp_path / "f.csv"
    make(p)
    with pytest.raises(FileRefused, match=message) as info:
        files.read_regular(p, 100)
    assert str(info.value).startswith(f"{p}: ")


def test_devices_and_a_fifo_without_writer_do_not_block():
    for dev in ("/dev/zero", "/dev/urandom"):
        with pytest.raises(FileRefused, match="not a regular file"):
            files.read_regular(dev, 100)


def test_a_fifo_with_a_writer_is_refused_at_once(tmp_path):
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    fd = os.open(fifo, os.O_RDWR)  # a writer that never writes: a blocking read would hang
    try:
        t0 = time.monotonic()
        with pytest.raises(FileRefused, match="FIFO"):
            files.read_regular(fifo, 100)
        assert time.monotonic() - t0 < 5
    finally:
        os.close(fd)


def test_a_sparse_huge_file_is_refused_from_its_size_before_anything_is_read(tmp_path):
    p = tmp_path / "sparse.csv"
    with open(p, "wb") as f:
        size = 1 << 40
        try:
            f.truncate(size)  # 1 TB of holes
        except OSError:
            size = 1 << 33
            f.truncate(size)
    with pytest.raises(FileRefused, match=f"{size} bytes, more than the 1000000"):
        files.read_regular(p, 1_000_000)


def test_a_file_growing_past_the_bound_while_read_is_refused(tmp_path):
    p = tmp_path / "grows.csv"
    p.write_bytes(b"a" * 100)
    with files.open_regular(p, 150) as f:
        with open(p, "ab") as g:
            g.write(b"b" * 100)  # now 200 bytes, after the size was checked
        with pytest.raises(FileRefused, match="more than the 150 bytes"):
            f.read()


def test_a_bad_name_is_one_clear_error():
    with pytest.raises(FileRefused, match="not a valid file name"):
        files.read_regular("a\0b", 10)
    with pytest.raises(FileRefused, match="not a valid file name"):
        files.read_regular("a\ud800b", 10)
    with pytest.raises(FileRefused, match="no such file") as info:
        files.read_regular("a\udcffb", 10)  # the byte 0xff: a valid name, printed safely
    str(info.value).encode("ascii")


@CASES
@given(data=st.binary(max_size=3000), limit=st.integers(0, 3000), chunked=st.booleans())
def test_the_bound_is_exact(tmp_path, data, limit, chunked):
    p = tmp_path / "d.bin"
    p.write_bytes(data)
    if len(data) > limit:
        with pytest.raises(FileRefused, match=f"{len(data)} bytes"):
            files.read_regular(p, limit)
        return
    with files.open_regular(p, limit) as f:
        got = b"".join(iter(lambda: f.read(7), b"")) if chunked else f.read()
    assert got == data


# --- the directory rule ---------------------------------------------------------------------
@CASES
@given(
    uid=st.sampled_from([0, 1000, OTHER]),
    mode=st.integers(0, 0o7777),
)
def test_directory_rule(uid, mode):
    fake = os.stat_result((stat.S_IFDIR | mode, 1, 1, 2, uid, 0, 4096, 0, 0, 0))
    why = files.directory_problem(fake, euid=1000)
    writable_by_others = mode & 0o022
    ok = uid in (0, 1000) and (not writable_by_others or mode & stat.S_ISVTX)
    assert (why is None) == bool(ok), (oct(mode), uid, why)
    assert files.is_shared(fake) == bool(writable_by_others and mode & stat.S_ISVTX)


def test_a_plain_directory_is_opened_and_missing_ones_are_created_private(tmp_path):
    with files.open_directory(tmp_path / "a" / "b", create=True) as d:
        assert not d.shared
        fd = d.create("x")
        os.close(fd)
    assert (tmp_path / "a" / "b" / "x").is_file()
    assert stat.S_IMODE(os.stat(tmp_path / "a").st_mode) & 0o022 == 0
    with pytest.raises(FileRefused, match="no such directory"):
        files.open_directory(tmp_path / "nope" / "deeper")


def test_a_group_writable_directory_is_refused_naming_it(tmp_path):
    bad = tmp_path / "g"
    bad.mkdir()
    bad.chmod(0o775)
    with pytest.raises(UnsafePath, match=f"{bad}: writable by group"):
        files.open_directory(bad / "sub", create=True)
    assert not (bad / "sub").exists()


def test_a_file_on_the_way_is_not_a_directory(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(FileRefused, match=": is a regular file, not a directory"):
        files.open_directory(tmp_path / "f" / "d", create=True)


def test_trusted_links_on_the_way_are_followed(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "abs").symlink_to(real)
    (tmp_path / "rel").symlink_to("real")
    for via in ("abs", "rel"):
        with files.open_directory(tmp_path / via) as d:
            os.close(d.create(f"from-{via}"))
    assert sorted(os.listdir(real)) == ["from-abs", "from-rel"]
    (tmp_path / "loop").symlink_to("loop")
    with pytest.raises(FileRefused, match="too many symbolic links"):
        files.open_directory(tmp_path / "loop")


def _shared_chain(tmp_path, depth):
    """``tmp_path/s0/s1/...``: each a sticky world-writable directory (like /tmp)."""
    chain = []
    d = tmp_path
    for i in range(depth):
        d = d / f"s{i}"
        d.mkdir()
        d.chmod(0o1777)
        chain.append(d)
    return chain


@needs_root
@CASES
@given(depth=st.integers(1, 4), data=st.data())
def test_another_users_link_at_any_component_is_not_followed(tmp_path_factory, depth, data):
    base = tmp_path_factory.mktemp("links")
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    chain = _shared_chain(base, depth)
    target = chain[-1] / "telemetry"
    parts = [*chain[1:], target]  # each can be replaced by a link planted in its shared parent
    k = data.draw(st.integers(0, len(parts) - 1))
    planted = parts[k]
    if planted.exists():
        import shutil

        shutil.rmtree(planted)
    planted.symlink_to(elsewhere)
    os.lchown(planted, OTHER, OTHER)
    before = snapshot(elsewhere)
    with pytest.raises(UnsafePath, match=f"{planted}: is a symbolic link owned by uid {OTHER}"):
        files.open_directory(target, create=True)
    assert snapshot(elsewhere) == before
    # the same link made by root (or by us) is trusted: it is followed, and the target checked
    os.lchown(planted, 0, 0)
    with files.open_directory(target, create=True) as d:
        assert d.path_walked.startswith(str(elsewhere))


@needs_root
@CASES
@given(depth=st.integers(1, 4), data=st.data())
def test_another_users_directory_at_any_component_is_refused(tmp_path_factory, depth, data):
    base = tmp_path_factory.mktemp("owned")
    chain = _shared_chain(base, depth)
    k = data.draw(st.integers(0, depth - 1))
    os.chown(chain[k], OTHER, OTHER)
    with pytest.raises(UnsafePath, match=f"{chain[k]}: owned by uid {OTHER}"):
        files.open_directory(chain[-1] / "t", create=True)
    assert not (chain[-1] / "t").exists()


def test_a_directory_swapped_after_the_check_does_not_redirect_writes(tmp_path):
    d_path = tmp_path / "tel"
    d_path.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with files.open_directory(d_path) as d:
        os.rename(d_path, tmp_path / "moved")
        d_path.symlink_to(elsewhere)  # the parent swapped for a link
        assert not d.still_at_path()
        os.close(d.create("run.csv"))
        assert d.rename("run.csv", "run.1.csv")
    assert os.listdir(elsewhere) == []
    assert os.listdir(tmp_path / "moved") == ["run.1.csv"]


def test_a_removed_directory_is_noticed(tmp_path):
    d_path = tmp_path / "tel"
    d_path.mkdir()
    with files.open_directory(d_path) as d:
        assert d.still_at_path()
        os.rmdir(d_path)
        assert not d.still_at_path()
        d_path.mkdir()  # recreated: another directory
        assert not d.still_at_path()
        with pytest.raises(FileNotFoundError):
            d.create("x")


# --- entries --------------------------------------------------------------------------------
def _plant(d, name, kind, elsewhere):
    p = d / name
    if kind == "symlink":
        p.symlink_to(elsewhere / "victim")
    elif kind == "dangling":
        p.symlink_to(elsewhere / "nothing-yet")
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "dir":
        p.mkdir()
    elif kind == "hardlink":
        os.link(elsewhere / "victim", p)
    elif kind == "socket":
        import socket

        s = socket.socket(socket.AF_UNIX)
        s.bind(str(p))
        s.close()
    return p


KINDS = ["symlink", "dangling", "fifo", "dir", "hardlink", "socket"]


@pytest.mark.parametrize("kind", KINDS)
def test_no_link_fifo_or_hard_link_at_our_name_is_opened_created_or_removed(tmp_path, kind):
    d_path = tmp_path / "d"
    d_path.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "victim").write_text("keep me\n")
    planted = _plant(d_path, "run.csv", kind, elsewhere)
    before = snapshot(elsewhere), os.lstat(planted)
    with files.open_directory(d_path) as d:
        with pytest.raises(UnsafePath):
            d.own("run.csv")
        with pytest.raises(UnsafePath):
            d.open("run.csv")
        with pytest.raises(FileExistsError):
            d.create("run.csv")
        with pytest.raises(UnsafePath):
            d.unlink("run.csv")
        os.close(d.create("mine.csv"))
        with pytest.raises(UnsafePath):
            d.rename("mine.csv", "run.csv")
        with pytest.raises(UnsafePath):
            d.rename("run.csv", "other.csv")
        os.unlink(d_path / "mine.csv")
    assert (snapshot(elsewhere), os.lstat(planted)) == before
    assert (elsewhere / "victim").read_text() == "keep me\n"
    assert not (elsewhere / "nothing-yet").exists()


@needs_root
def test_in_a_shared_directory_only_our_own_files_are_used(tmp_path):
    shared = tmp_path / "tmp"
    shared.mkdir()
    shared.chmod(0o1777)
    (shared / "theirs.csv").write_text("x")
    os.chown(shared / "theirs.csv", OTHER, OTHER)
    (shared / "mine.csv").write_text("y")
    with files.open_directory(shared) as d:
        assert d.shared
        assert d.own("mine.csv") is not None
        with pytest.raises(UnsafePath, match=f"owned by uid {OTHER} in the shared directory"):
            d.open("theirs.csv")
        with pytest.raises(UnsafePath):
            d.rename("mine.csv", "theirs.csv")
    assert (shared / "theirs.csv").read_text() == "x"


def test_unlink_by_inode_removes_only_that_very_file(tmp_path):
    import socket

    d_path = tmp_path / "run"
    d_path.mkdir()
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(d_path / "status.sock"))
    with files.open_directory(d_path) as d:
        ours = d.entry("status.sock")
        os.unlink(d_path / "status.sock")
        s2 = socket.socket(socket.AF_UNIX)
        s2.bind(str(d_path / "status.sock"))  # another daemon's socket now
        assert not d.unlink("status.sock", inode=(ours.st_dev, ours.st_ino))
        assert (d_path / "status.sock").exists()
        now = d.entry("status.sock")
        assert d.unlink("status.sock", inode=(now.st_dev, now.st_ino))
    s.close()
    s2.close()
    assert not (d_path / "status.sock").exists()


def test_a_name_planted_between_check_and_rename_is_not_replaced(tmp_path, monkeypatch):
    d_path = tmp_path / "d"
    d_path.mkdir()
    (tmp_path / "victim").write_text("v")
    with files.open_directory(d_path) as d:
        os.close(d.create("a"))
        real_own = d.own

        def own_then_plant(name):
            st_ = real_own(name)
            if name == "b":  # after the check of the free name, before the rename
                os.symlink(tmp_path / "victim", d_path / "b")
            return st_

        monkeypatch.setattr(d, "own", own_then_plant)
        try:
            d.rename("a", "b")
        except UnsafePath:
            pass
        else:  # renameat2 unavailable here: the plain rename replaced the link, not its target
            assert not os.path.islink(d_path / "b")
    assert (tmp_path / "victim").read_text() == "v"


def test_lock_holder_names_the_process_holding_a_flock(tmp_path):
    import fcntl
    import subprocess
    import sys

    p = tmp_path / "l"
    p.write_text("")
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl,sys,time; f=open(sys.argv[1]); fcntl.flock(f, fcntl.LOCK_EX); "
            "print('locked', flush=True); time.sleep(60)",
            str(p),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().strip() == "locked"
        fd = os.open(p, os.O_RDONLY)
        try:
            with pytest.raises(OSError) as info:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            assert info.value.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
            assert files.lock_holder(fd) in (child.pid, None)  # None: /proc/locks hidden
        finally:
            os.close(fd)
    finally:
        child.kill()
        child.wait()


def test_a_reader_never_blocks_on_a_fifo_swapped_in(tmp_path):
    """A FIFO put where a regular file was: the reader answers at once (thread watchdog)."""
    p = tmp_path / "x"
    os.mkfifo(p)
    out: list[BaseException] = []

    def read():
        try:
            files.read_regular(p, 10)
        except FileRefused as exc:
            out.append(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(10)
    assert not t.is_alive() and out


def test_os_errors_name_the_whole_path(tmp_path):
    with pytest.raises(FileRefused, match=r"^/proc/no-such: cannot create it"):
        files.open_directory("/proc/no-such/dir", create=True)
    d_path = tmp_path / "ro"
    d_path.mkdir()
    with files.open_directory(d_path) as d:
        os.close(d.create("x"))
        with pytest.raises(FileExistsError) as info:
            d.create("x")
        assert info.value.filename == str(d_path / "x")
