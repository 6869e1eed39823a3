"""Files under the data directory, opened without following symlinks and written through temporary files
that are created exclusively (a planted ``*.tmp`` link, or a link in place of a trial's folder or file,
must never make the console read or overwrite a file elsewhere).

The data directory itself (``--data-dir``) is the user's choice and may be a link; nothing under it is
followed: each folder is checked with ``lstat`` and each file is opened with ``O_NOFOLLOW``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def real_dir(path: Path) -> bool:
    """Whether ``path`` is a directory and not a symlink."""
    try:
        return stat.S_ISDIR(os.lstat(path).st_mode)
    except OSError:
        return False


def check_real_dir(path: Path) -> None:
    """OSError unless ``path`` is a directory itself (not a link to one)."""
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        raise OSError(errno.ELOOP, f"{path} is a symlink; links in the data directory are not followed")
    if not stat.S_ISDIR(st.st_mode):
        raise OSError(errno.ENOTDIR, f"{path} is not a directory")


def open_regular(path: str | os.PathLike[str]) -> int:
    """A read-only descriptor of ``path``, refused (OSError) when it is a symlink or not a regular file."""
    try:
        fd = os.open(path, os.O_RDONLY | _NOFOLLOW | _CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OSError(errno.ELOOP, f"{path} is a symlink; links in the data directory are not "
                          f"followed") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, f"{path} is not a regular file")
    return fd


@contextlib.contextmanager
def open_read(path: str | os.PathLike[str]) -> Iterator[IO[bytes]]:
    """``path`` opened for reading in binary, never through a symlink."""
    with os.fdopen(open_regular(path), "rb") as f:
        yield f


def read_bounded(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """At most ``max_bytes`` + 1 bytes of ``path`` (never through a symlink): the caller sees it was over."""
    with open_read(path) as f:
        return f.read(max_bytes + 1)


def regular_file(path: Path) -> bool:
    """Whether ``path`` is a regular file itself (not a link to one)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


@contextlib.contextmanager
def atomic_writer(path: Path, *, sync: bool = False) -> Iterator[IO[bytes]]:
    """A binary file that replaces ``path`` when the block ends without an exception.

    It is written as a new file of an unguessable name beside ``path``, created with ``O_EXCL |
    O_NOFOLLOW`` (so no existing file or link is ever opened for writing), then renamed over ``path``
    (a rename replaces a link at ``path`` itself, never its target). On an error it is removed."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o644)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            if sync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic(path: Path, data: bytes, *, sync: bool = False) -> None:
    """``data`` into ``path`` through :func:`atomic_writer`."""
    with atomic_writer(path, sync=sync) as f:
        f.write(data)
