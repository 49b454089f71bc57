"""File-system safety: the one place that opens files for writing, checks the directories they
live in, and reads regular files with a bound.

The daemon usually runs as root or as a service user on a computer shared with other software,
with ``fs.protected_symlinks=0`` on many embedded images. Everything it creates, appends to,
renames or removes goes through a :class:`Directory`: a descriptor on the directory, taken once
by :func:`open_directory` after a walk from ``/`` that checks every directory on the way, so a
parent swapped for a link afterwards cannot redirect a write (every later operation is ``openat``,
``renameat``, ``unlinkat`` relative to that descriptor).

**The rule for a directory the daemon writes into** (:func:`directory_problem`), applied to the
directory and to every directory above it, each as reached:

* it is owned by root or by this process's effective user (a directory another user owns can be
  emptied and refilled with links by that user);
* it is not writable by group or others, unless it is sticky (``/tmp``, mode 1777): there others
  can add names but not rename or remove ours, so it is *shared*, and in a shared directory only
  entries owned by this user are used (a link, directory or file another user made there is
  refused). A group-writable directory is refused even when the group has one member: who is in
  a group cannot be checked from here.

A symbolic link on the way to the directory is followed only if it is trustworthy: in a
directory that is not shared (only root or the owner could have made it), or, in a shared one,
owned by this user or root (``fs.protected_symlinks`` applies the same test, where it is on).
The last component of a file name is never followed: the daemon makes no links, so a link at one
of its own names was put there by someone else, and it is refused with one line naming it.

**Entries the daemon uses** (:meth:`Directory.own`): a regular file with one link (a hard link
to another file, planted with ``fs.protected_hardlinks=0``, has two), owned by this user when the
directory is shared. A FIFO, socket, device, directory or link at the name is refused before it
is opened, and files are opened with ``O_NOFOLLOW | O_NONBLOCK | O_NOCTTY`` so a name swapped
after the check cannot block, follow or take a terminal; new files are created with ``O_EXCL``.

**Reading** (:func:`open_regular`, :func:`read_regular`): one bounded reader for the files a
person hands the daemon or its tools (config, replay records, telemetry). It follows links
(reading through them writes nothing), refuses what is not a regular file without blocking on
it, checks the size before allocating anything, reads at most ``max_bytes`` even when the file
grows meanwhile, and names the file in every error.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import io
import os
import stat
from collections.abc import Iterator

#: Links followed on the way to a directory before the walk gives up (the kernel's own limit).
MAX_SYMLINKS = 40
_O_PATH = getattr(os, "O_PATH", 0)  # Linux: a descriptor for lookups only (no read permission)
_DIR_FLAGS = os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC | (_O_PATH or os.O_RDONLY)
_FILE_FLAGS = os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK | os.O_NOCTTY


class FileRefused(OSError):
    """A file or directory that cannot be used as asked. ``str()`` gives ``<path>: <reason>``;
    ``filename`` is the path and ``strerror`` the reason, as for any OSError."""

    def __init__(self, code: int, reason: str, path: str | os.PathLike[str]) -> None:
        super().__init__(code, reason, shown(path))

    def __str__(self) -> str:
        return f"{self.filename}: {self.strerror}"


class UnsafePath(FileRefused):
    """A path the daemon will not write through: a link, an entry or directory another user
    could control (``errno.EPERM``)."""

    def __init__(self, reason: str, path: str | os.PathLike[str]) -> None:
        super().__init__(errno.EPERM, reason, path)


def shown(path: str | os.PathLike[str] | bytes) -> str:
    """``path`` as text safe to print (``ascii()`` of it when it holds a NUL or a character that
    cannot be encoded)."""
    text = os.fsdecode(path) if isinstance(path, bytes) else os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeError:
        return ascii(text)
    return ascii(text) if "\0" in text else text


def _valid_name(path: str | os.PathLike[str]) -> str:
    """``path`` as a str the OS accepts, else FileRefused (a NUL, a lone surrogate)."""
    p = os.fspath(path)
    try:
        if "\0" in p:
            raise ValueError("NUL")
        os.fsencode(p)
    except (ValueError, UnicodeError):
        raise FileRefused(
            errno.EINVAL, "not a valid file name (NUL or unencodable character)", p
        ) from None
    return p


def _writers(mode: int) -> str:
    who = [w for bit, w in ((stat.S_IWGRP, "group"), (stat.S_IWOTH, "others")) if mode & bit]
    return " and ".join(who)


def directory_problem(st: os.stat_result, euid: int | None = None) -> str | None:
    """Why a directory with status ``st`` is not one to write in (None: it is).

    Owned by root or ``euid`` (default: this process's effective user), and not writable by group
    or others unless sticky (then it is :func:`is_shared`). See the module docstring.
    """
    euid = os.geteuid() if euid is None else euid
    if not stat.S_ISDIR(st.st_mode):
        return "not a directory"
    if st.st_uid not in (0, euid):
        return f"owned by uid {st.st_uid}, not by this user ({euid}) or root"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        return (
            f"writable by {_writers(st.st_mode)} (mode {stat.S_IMODE(st.st_mode):04o}) and not "
            "sticky: another user could swap the files in it"
        )
    return None


def is_shared(st: os.stat_result) -> bool:
    """A sticky directory others can add names to (``/tmp``): only our own entries are used."""
    return bool(st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)) and bool(st.st_mode & stat.S_ISVTX)


def _kind(mode: int) -> str:
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"  # (a door, a whiteout: nothing to use)


def _join(where: str, name: str) -> str:
    return name if not where else (where.rstrip("/") + "/" + name if where != "/" else "/" + name)


class Directory:
    """A checked directory, held by a descriptor; every operation is relative to it.

    ``path`` is the path it was opened by (for messages and :meth:`still_at_path`), ``st`` its
    status when checked, ``shared`` whether others may add names to it (sticky).
    """

    def __init__(self, fd: int, path: str, st: os.stat_result) -> None:
        self.fd = fd
        self.path = path
        self.st = st
        self.shared = is_shared(st)
        self.euid = os.geteuid()
        self.path_walked = path  # the physical path the walk reached it by (links resolved)

    # -- life ---------------------------------------------------------------------------------
    def close(self) -> None:
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> Directory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def still_at_path(self) -> bool:
        """True while ``path`` still leads to this directory (not removed, renamed or swapped)."""
        try:
            st = os.stat(self.path)
            mine = os.fstat(self.fd)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino) and mine.st_nlink > 0

    def name(self, entry: str) -> str:
        """``entry``'s path, for messages."""
        return _join(self.path, entry)

    @contextlib.contextmanager
    def _named(self, name: str) -> Iterator[None]:
        """OS errors of a call relative to this directory name the whole path, not ``name``."""
        try:
            yield
        except FileRefused:
            raise
        except OSError as exc:
            if exc.filename in (name, None) and exc.errno is not None:
                raise type(exc)(exc.errno, exc.strerror, self.name(name)) from None
            raise

    # -- entries ------------------------------------------------------------------------------
    def entry(self, name: str) -> os.stat_result | None:
        """The status of ``name`` in this directory, links not followed (None: no such entry)."""
        _check_entry_name(name)
        try:
            with self._named(name):
                return os.stat(name, dir_fd=self.fd, follow_symlinks=False)
        except FileNotFoundError:
            return None

    def problem(self, name: str, st: os.stat_result) -> str | None:
        """Why the entry ``name`` (status ``st``) is not one the daemon may use (None: it is)."""
        if not stat.S_ISREG(st.st_mode):
            kind = _kind(st.st_mode)
            what = "not followed" if stat.S_ISLNK(st.st_mode) else "not a regular file"
            return f"is {kind}: {what}" if kind != what else what
        if st.st_nlink != 1:
            return f"has {st.st_nlink} hard links: another name shares this file"
        if self.shared and st.st_uid != self.euid:
            return (
                f"owned by uid {st.st_uid} in the shared directory {self.path} "
                "(another user's file)"
            )
        return None

    def own(self, name: str) -> os.stat_result | None:
        """The status of ``name`` when it is an entry the daemon may use; None when there is no
        such entry; UnsafePath naming it otherwise (see :meth:`problem`)."""
        st = self.entry(name)
        if st is not None:
            why = self.problem(name, st)
            if why is not None:
                raise UnsafePath(why, self.name(name))
        return st

    # -- files --------------------------------------------------------------------------------
    def create(self, name: str, flags: int = os.O_RDWR, mode: int = 0o644) -> int:
        """Create ``name`` (it must not exist: ``O_EXCL``, which also refuses a link there) and
        return its descriptor. FileExistsError when the name is taken."""
        _check_entry_name(name)
        with self._named(name):
            fd = os.open(name, flags | os.O_CREAT | os.O_EXCL | _FILE_FLAGS, mode, dir_fd=self.fd)
        try:
            st = os.fstat(fd)
            why = self.problem(name, st)
            if why is not None:  # cannot happen with O_EXCL; checked all the same
                raise UnsafePath(why, self.name(name))
        except BaseException:
            os.close(fd)
            raise
        return fd

    def open(self, name: str, flags: int = os.O_RDWR) -> tuple[int, os.stat_result] | None:
        """Open the existing entry ``name`` (checked with :meth:`own` first, and its descriptor
        checked to be that same file); None when there is no such entry."""
        st = self.own(name)
        if st is None:
            return None
        try:
            with self._named(name):
                fd = os.open(name, flags | _FILE_FLAGS, dir_fd=self.fd)
        except FileNotFoundError:
            return None
        except OSError as exc:
            if exc.errno == errno.ELOOP:  # swapped for a link after the check
                raise UnsafePath("is a symbolic link: not followed", self.name(name)) from None
            raise
        try:
            fst = os.fstat(fd)
            why = self.problem(name, fst)
            if why is None and (fst.st_dev, fst.st_ino) != (st.st_dev, st.st_ino):
                why = "was replaced while being opened"
            if why is not None:
                raise UnsafePath(why, self.name(name))
        except BaseException:
            os.close(fd)
            raise
        return fd, fst

    def rename(self, src: str, dst: str) -> bool:
        """Rename our entry ``src`` to ``dst`` within this directory, replacing ``dst`` only if it
        is ours too. False when ``src`` does not exist; UnsafePath when either is not ours.

        Where ``dst`` is free it is taken with ``RENAME_NOREPLACE``, so a name planted between
        the check and the rename is not replaced either (the file system permitting)."""
        if self.own(src) is None:
            return False
        with self._named(src):
            if self.own(dst) is None and _rename_noreplace(self.fd, src, dst, self.name(dst)):
                return True
            os.rename(src, dst, src_dir_fd=self.fd, dst_dir_fd=self.fd)
        return True

    def unlink(self, name: str, inode: tuple[int, int] | None = None) -> bool:
        """Remove ``name``: our regular file (:meth:`own`), or, with ``inode`` ``(st_dev,
        st_ino)``, whatever entry is still that very file (a socket the caller created).
        False when there is no such entry, or (with ``inode``) it is another file now."""
        if inode is None:
            if self.own(name) is None:
                return False
        else:
            st = self.entry(name)
            if st is None or (st.st_dev, st.st_ino) != inode:
                return False
        try:
            with self._named(name):
                os.unlink(name, dir_fd=self.fd)
        except FileNotFoundError:
            return False
        return True


_RENAME_NOREPLACE = 1


def _rename_noreplace(dirfd: int, src: str, dst: str, shown_dst: str) -> bool:
    """``renameat2(dirfd, src, dirfd, dst, RENAME_NOREPLACE)``: True when done; False when the
    C library or file system lacks it (the caller renames plainly); UnsafePath when ``dst``
    appeared meanwhile."""
    try:
        from hal.base import libc

        fn = libc().renameat2
    except (OSError, AttributeError):
        return False
    if fn(dirfd, os.fsencode(src), dirfd, os.fsencode(dst), _RENAME_NOREPLACE) == 0:
        return True
    code = ctypes.get_errno()
    if code == errno.EEXIST:
        raise UnsafePath("appeared while the file beside it was renamed onto it", shown_dst)
    if code in (errno.ENOSYS, errno.EINVAL):
        return False
    raise OSError(code, os.strerror(code), shown_dst)


def lock_holder(fd: int) -> int | None:
    """The PID holding a ``flock`` on the file open as ``fd``, from ``/proc/locks`` (None when
    not found: no such lock, no ``/proc``, or a PID outside this PID namespace)."""
    try:
        st = os.fstat(fd)
        with open("/proc/locks", encoding="ascii", errors="replace") as f:
            lines = f.read(1 << 20).splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        if len(parts) < 6 or parts[1] != "FLOCK":
            continue
        pid, where = parts[4], parts[5].split(":")
        if len(where) != 3 or not where[2].isdigit() or int(where[2]) != st.st_ino:
            continue
        try:
            dev = (int(where[0], 16), int(where[1], 16))
        except ValueError:
            continue
        if dev == (os.major(st.st_dev), os.minor(st.st_dev)) and pid.isdigit() and int(pid) > 0:
            return int(pid) if int(pid) != os.getpid() else None
    return None


def _check_entry_name(name: str) -> None:
    if not name or "/" in name or name in (".", ".."):
        raise FileRefused(errno.EINVAL, "not a plain file name", name)


def open_directory(
    path: str | os.PathLike[str], *, create: bool = False, mode: int = 0o755
) -> Directory:
    """Walk to directory ``path`` from ``/``, checking every directory on the way (and every link
    followed) with :func:`directory_problem`; return it as a :class:`Directory`.

    With ``create``, missing directories are made (``mode``, then checked like the rest). Raises
    UnsafePath naming the component that breaks the rule, FileRefused for a component that is not
    a directory or a missing one (without ``create``), OSError for what the OS refuses.
    """
    d, missing = walk(path, create=create, mode=mode)
    if missing:
        d.close()
        raise FileRefused(errno.ENOENT, "no such directory", _join(d.path_walked, missing[0]))
    return d


def walk(
    path: str | os.PathLike[str], *, create: bool = False, mode: int = 0o755
) -> tuple[Directory, list[str]]:
    """:func:`open_directory`, but a missing part ends the walk instead of failing it: returns
    the deepest existing directory (checked) and the components still missing after it (empty
    when ``path`` exists, and always with ``create``). For checks that must create nothing."""
    given = _valid_name(path)
    full = given if given.startswith("/") else os.getcwd().rstrip("/") + "/" + given
    todo = full.split("/")
    fd = os.open("/", _DIR_FLAGS)
    where = "/"
    links = 0
    try:
        st = os.fstat(fd)
        why = directory_problem(st)
        if why is not None:
            raise UnsafePath(why, "/")
        while todo:
            part = todo.pop(0)
            if part in ("", "."):
                continue
            here = _join(where, part)
            try:
                est = os.stat(part, dir_fd=fd, follow_symlinks=False)
            except FileNotFoundError:
                if not create:
                    d = Directory(fd, where, st)
                    d.path_walked = where
                    return d, [part, *(c for c in todo if c not in ("", "."))]
                try:
                    os.mkdir(part, mode, dir_fd=fd)
                except FileExistsError:  # made meanwhile: checked below
                    pass
                except OSError as exc:
                    raise FileRefused(
                        exc.errno or errno.EIO, f"cannot create it: {exc.strerror}", here
                    ) from None
                todo.insert(0, part)
                continue
            if stat.S_ISLNK(est.st_mode):
                if is_shared(st) and est.st_uid not in (0, os.geteuid()):
                    raise UnsafePath(
                        f"is a symbolic link owned by uid {est.st_uid} in the shared directory "
                        f"{where}: not followed",
                        here,
                    )
                links += 1
                if links > MAX_SYMLINKS:
                    raise FileRefused(errno.ELOOP, "too many symbolic links", here)
                target = os.readlink(part, dir_fd=fd)
                todo[:0] = target.split("/")
                if target.startswith("/"):
                    nfd = os.open("/", _DIR_FLAGS)
                    os.close(fd)
                    fd, where, st = nfd, "/", os.fstat(nfd)
                continue
            if not stat.S_ISDIR(est.st_mode):
                raise FileRefused(errno.ENOTDIR, f"is {_kind(est.st_mode)}, not a directory", here)
            try:
                nfd = os.open(part, _DIR_FLAGS, dir_fd=fd)
            except OSError as exc:
                if exc.errno in (errno.ELOOP, errno.ENOTDIR):  # swapped after the check
                    raise UnsafePath("was replaced while being checked", here) from None
                raise
            os.close(fd)
            fd = nfd
            st = os.fstat(fd)
            where = here if part != ".." else (os.path.dirname(where.rstrip("/")) or "/")
            why = directory_problem(st)
            if why is not None:
                raise UnsafePath(why, where)
        d = Directory(fd, given, st)
        d.path_walked = where
        return d, []
    except BaseException:
        os.close(fd)
        raise


def split(path: str | os.PathLike[str]) -> tuple[str, str]:
    """``path`` as (directory, file name); FileRefused when it names no file."""
    p = _valid_name(path)
    head, _, name = p.rpartition("/")
    if name in ("", ".", ".."):
        raise FileRefused(errno.EINVAL, "names a directory, not a file", p)
    if not head and p.startswith("/"):
        head = "/"
    return head or ".", name


# --- bounded reading -------------------------------------------------------------------------
class _Bounded(io.RawIOBase):
    """A descriptor read at most ``limit`` bytes far (a file growing while read is refused).

    Seekable, for the readers of indexed formats (MDF4, MCAP) that jump to a summary at the end:
    the bound is on the offset read up to, so a sequential read sees exactly ``limit`` bytes and
    a seek changes nothing of it."""

    def __init__(self, fd: int, limit: int, path: str) -> None:
        self._fd = fd
        self._limit = limit
        self._path = path

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._fd

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self._fd, offset, whence)

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def readinto(self, b) -> int:  # type: ignore[override]
        left = self._limit - self.tell()
        n = os.readv(self._fd, [memoryview(b)[: max(1, min(len(b), left + 1))]])
        if n > left:
            raise FileRefused(
                errno.EFBIG, f"more than the {self._limit} bytes read at once", self._path
            )
        return n

    def close(self) -> None:
        if not self.closed:
            with contextlib.suppress(OSError):
                os.close(self._fd)
        super().close()


@contextlib.contextmanager
def open_regular(
    path: str | os.PathLike[str], max_bytes: int, what: str = "file"
) -> Iterator[io.BufferedReader]:
    """Open ``path`` for reading as a binary stream that ends after at most ``max_bytes``.

    Refused with FileRefused (``<path>: <reason>``), before anything is allocated: a missing
    file (``no such file``), a directory, FIFO, socket or device (``not a regular file (...)``,
    without blocking on a FIFO), a file larger than ``max_bytes`` (its size from ``fstat``, so a
    sparse file of terabytes costs nothing), a name with a NUL. A file that grows past
    ``max_bytes`` while read raises FileRefused from the read. Other OS errors are FileRefused
    ``cannot read: <reason>``.
    """
    p = _valid_name(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except (FileNotFoundError, NotADirectoryError):
        raise FileRefused(errno.ENOENT, "no such file", p) from None
    except OSError as exc:
        raise FileRefused(exc.errno or errno.EIO, f"cannot read: {exc.strerror}", p) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO, socket or device"
            raise FileRefused(errno.EINVAL, f"not a regular file ({kind})", p)
        if st.st_size > max_bytes:
            raise FileRefused(
                errno.EFBIG,
                f"{st.st_size} bytes, more than the {max_bytes} read at once for a {what}",
                p,
            )
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    raw = _Bounded(fd, max_bytes, p)
    with io.BufferedReader(raw, buffer_size=1 << 16) as f:
        try:
            yield f
        except FileRefused:
            raise
        except OSError as exc:
            raise FileRefused(
                exc.errno or errno.EIO, f"cannot read: {exc.strerror or exc}", p
            ) from None


def read_regular(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> bytes:
    """The bytes of regular file ``path``, at most ``max_bytes`` (see :func:`open_regular`)."""
    with open_regular(path, max_bytes, what) as f:
        return f.read()
