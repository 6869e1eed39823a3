"""The pseudo-terminal the emulator sits behind: the host opens its slave side like a USB adapter."""

from __future__ import annotations

import contextlib
import os
import tempfile
import tty
from pathlib import Path


class PtyLink:
    """One pty pair plus a stable symlink to its slave (like /dev/serial/by-id on a real PC).

    The emulator keeps its own slave fd open so that the host closing and reopening the port
    never gives the master EIO. :meth:`close` closes both ends: the host's next read or write fails
    and the device path disappears, as when a U2D2 is unplugged.
    """

    def __init__(self, *, link_dir: Path | None = None) -> None:
        self.master_fd = -1
        self.slave_fd = -1
        self.device_path = ""
        self._own_dir = link_dir is None
        # Our own folder is made at the first open, not here: an emulator built and never started (a
        # unit test's) must leave nothing behind in /tmp.
        self._link_dir = Path(link_dir) if link_dir is not None else None

    @property
    def stable_path(self) -> Path:
        """A symlink that follows the current pty across :meth:`open` calls (there from the first one)."""
        if self._link_dir is None:
            raise RuntimeError("the pty was never opened: it has no stable link yet")
        return self._link_dir / "ttyMILR"

    def open(self) -> str:
        """Create a fresh pty; returns the slave device path."""
        master, slave = os.openpty()
        # Raw: no echo, no CR/LF translation, 8-bit clean, before any host opens it.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master_fd, self.slave_fd = master, slave
        self.device_path = os.ttyname(slave)
        if self._link_dir is None:
            self._link_dir = Path(tempfile.mkdtemp(prefix="milr-emu-"))
        tmp = self.stable_path.with_name(self.stable_path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(self.device_path)
        tmp.replace(self.stable_path)
        return self.device_path

    @property
    def is_open(self) -> bool:
        return self.master_fd >= 0

    def close(self) -> None:
        """Close both ends (idempotent)."""
        for name in ("master_fd", "slave_fd"):
            fd = getattr(self, name)
            if fd >= 0:
                setattr(self, name, -1)
                with contextlib.suppress(OSError):
                    os.close(fd)

    def remove_link(self) -> None:
        """Remove the stable symlink (and its temporary directory if we made it)."""
        if self._link_dir is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.stable_path.unlink()
        if self._own_dir:
            with contextlib.suppress(OSError):
                self._link_dir.rmdir()
