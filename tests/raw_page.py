"""A hand-made websocket client of a viser server: a page as any program could write one.

It connects as viser's browser client does (the version subprotocol, a
first camera message), decodes every window the server sends (zstd, then
msgpack, as scripts/console_latency.py reads them), and can send any message,
well-formed or not.
"""

from __future__ import annotations

import struct
import threading
import time

import msgspec
import viser
import zstandard
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect


class RawPage:
    def __init__(self, port: int, path: str = "/") -> None:
        self.socket = connect(
            f"ws://127.0.0.1:{port}{path}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            compression=None,
        )
        self.received: list[dict] = []
        # (time.monotonic at arrival, bytes, whether it moved the scene) of each window
        self.windows: list[tuple[float, int, bool]] = []
        self.closed = threading.Event()
        self._lock = threading.Lock()
        self._decompress = zstandard.ZstdDecompressor()
        threading.Thread(target=self._read, daemon=True).start()
        # a page counts as connected once its camera arrives
        self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (-3.0, -6.0, 3.0),
                "fov": 0.9,
                "near": 0.01,
                "far": 1000.0,
                "image_height": 850,
                "image_width": 1400,
                "look_at": (-1.0, 0.0, 0.8),
                "up_direction": (0.0, 0.0, 1.0),
            }
        )

    def _read(self) -> None:
        try:
            while True:
                data = self.socket.recv()
                size, compressed = struct.unpack_from("<QQ", data, 0)
                window = msgspec.msgpack.decode(
                    self._decompress.decompress(data[16 : 16 + compressed], max_output_size=size)
                )
                moved = any(m["type"].startswith("Set") for m in window["messages"])
                with self._lock:
                    self.received.extend(window["messages"])
                    self.windows.append((time.monotonic(), len(data), moved))
        except (ConnectionClosed, OSError):
            self.closed.set()

    def send(self, message: dict) -> None:
        """Send a message; one to a connection the server closed is dropped (``closed`` says)."""
        try:
            self.socket.send(msgspec.msgpack.encode(message))
        except ConnectionClosed:
            self.closed.set()

    @property
    def close_reason(self) -> str | None:
        """What the server said when it closed the connection (None: still open)."""
        code = self.socket.close_code
        return None if code is None else f"{code} {self.socket.close_reason}"

    def update(self, uuid: str, **updates) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    def messages(self, kind: str | None = None) -> list[dict]:
        with self._lock:
            return [m for m in self.received if kind is None or m["type"] == kind]

    def element(self, kind: str, label: str, timeout_s: float = 10.0) -> str:
        """The uuid of the GUI element of this type and label the server sent this page."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for message in self.messages(kind):
                if message.get("props", {}).get("label") == label:
                    return message["uuid"]
            time.sleep(0.05)
        raise TimeoutError(f"no {kind} {label!r} came to this page")

    def labels(self, kind: str) -> set[str]:
        return {m.get("props", {}).get("label") for m in self.messages(kind)}

    def close(self) -> None:
        self.socket.close()
