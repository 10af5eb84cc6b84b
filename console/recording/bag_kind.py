"""Whether a path is a ROS 2 bag, from its name and first bytes: what `demo` asks of every
recording before it opens it, so it imports only mcap's reader (the import itself,
console.recording.ros2_import, is loaded for a bag only)."""

from __future__ import annotations

import io
import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import MCAP0_MAGIC

HEAD_BYTES = 4096  # an MCAP's header record, and SQLite's magic, are well within this
_SQLITE_START = b"SQLite format 3\x00"


def is_ros2_bag(path: Path) -> bool:
    """Whether ``path`` is a ROS 2 bag, from its name and first bytes only: a rosbag2 folder (with
    its metadata.yaml), a sqlite3 storage file (.db3), or an MCAP file of profile "ros2" (the
    console's own recordings are MCAP files of profile "")."""
    try:
        if path.is_dir():
            return (path / "metadata.yaml").is_file()
        if not path.is_file():
            return False
        with path.open("rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError:
        return False
    if path.suffix == ".db3":
        return head.startswith(_SQLITE_START)
    if not head.startswith(MCAP0_MAGIC):
        return False
    try:  # the header record is the file's first, a few dozen bytes: from the head alone
        return make_reader(io.BytesIO(head)).get_header().profile == "ros2"
    except (McapError, struct.error, ValueError):  # broken where a header should be
        return False
