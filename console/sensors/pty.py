"""A pseudo-terminal that a serial reader opens as the robot's port: how a replay or the simulator
feeds bytes through the live path (pyserial opens its slave end as a device)."""

from __future__ import annotations

import os
import tty
from pathlib import Path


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

    def write(self, data: bytes) -> None:
        if self._master is not None:
            os.write(self._master, data)

    def drop(self) -> None:
        """The port vanishes: the device node goes away under the reader."""
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.link.unlink(missing_ok=True)

    def close(self) -> None:
        self.drop()
