"""A pseudo-terminal that a serial reader opens as the robot's port: how a replay or the simulator
feeds bytes through the live path (pyserial opens its slave end as a device)."""

from __future__ import annotations

import os
import select
import tty
from collections.abc import Callable
from pathlib import Path

GONE_CHECK_S = 0.5  # a writer waiting on a full pty asks this often whether to go on


class PtySink:
    """A pseudo-terminal the reader opens as a serial device, at a fixed path (a symlink, like
    udev's)."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self._master: int | None = None
        self._slave: int | None = None
        self.open()

    def open(self) -> None:
        self._master, self._slave = os.openpty()
        # a serial line, not a terminal: no echo back to the board, no line editing
        tty.setraw(self._slave)
        tmp = self.link.with_name(self.link.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self._slave))
        tmp.replace(self.link)

    def write(self, data: bytes, gone: Callable[[], bool] | None = None) -> bool:
        """Write ``data`` whole, waiting while nobody reads (the pty's buffer is full); with
        ``gone``, asked every GONE_CHECK_S of such a wait, give up when it says the writer's
        reason to write is gone (the console that read it was killed): False then."""
        if self._master is None:
            return True
        view = memoryview(data)
        while view:
            if gone is not None:
                _, writable, _ = select.select([], [self._master], [], GONE_CHECK_S)
                if not writable:
                    if gone():
                        return False
                    continue
            view = view[os.write(self._master, view) :]
        return True

    def drop(self) -> None:
        """The port vanishes: the device node goes away under the reader."""
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.link.unlink(missing_ok=True)

    def close(self) -> None:
        self.drop()
