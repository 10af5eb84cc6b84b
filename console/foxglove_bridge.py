"""The console live in Foxglove: each tick's state published through the Foxglove SDK's
WebSocket server, as the same topics an ``export --foxglove`` writes, so Foxglove Studio can
watch a change while the console guides it.

Topics (console.recording.foxglove_view has their schemas): ``/tf`` and ``/joint_states`` at
each sensor frame; ``/scene/models`` (the robot's meshes and the attachment's, in their frames)
to each viewer that subscribes and when the attachment drawn changes; ``/guidance/scene`` and
``/guidance/numbers`` at the panel's 10 Hz; ``/guidance/log`` when the stage's words change;
``/camera/annotated`` (foxglove.CompressedImage), the camera image the panel shows, the
guidance drawn on it. Stamped with the wall clock at the tick: Foxglove plays a live source by
its own receive time.

Access: the bridge listens where the console's page does, with the page's rule. On this
machine only (loopback), the SDK's server is on that address and port itself. Reachable from
other machines, the port is a small proxy that lets in only a websocket whose path carries the
page's access token (``ws://host:P/<token path>``, refused with HTTP 403 before any data, as the
page's), and relays it to the SDK's server on loopback.

The work per tick is the derived messages' building (~0.7 ms; with the guidance, at 10 Hz,
~2 ms), in a process of the bridge's own, from the ticks the console hands it after each page
update is sent; the SDK sends them on its threads. The benchmark's ``foxglove_bridge`` row
measures the work and the console's latency with it on.
"""

from __future__ import annotations

import asyncio
import collections
import http
import logging
import multiprocessing
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.websocket import ChannelView, Client, ServerListener
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from console.config import ConsoleConfigs
from console.core.planner import ConsoleState
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.recording import encoding
from console.recording.derive import DerivedTick, PageShowing, WorldAnchor
from console.recording.foxglove_view import (
    GUIDANCE_LOG,
    MODELS,
    ShownMessages,
    attachment_models,
    robot_models,
    serialized,
    topic_schemas,
)
from console.sensors.source import SensorReading
from console.snapshot import ConsoleSnapshot, PanelImage

log = logging.getLogger(__name__)

ANNOTATED_IMAGE = "/camera/annotated"
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
QUEUE_TICKS = 100  # a second of the link's 100 Hz


@dataclass(frozen=True)
class _Tick:
    """What the bridge's process needs of one tick (pickled across: ~8 kB, ~0.1 ms)."""

    time_ns: int
    state: ConsoleState
    reading: SensorReading
    T_base_camera: np.ndarray | None
    image: PanelImage | None  # only when it is a new one: each JPEG crosses once


class FoxgloveBridge:
    """The console's side of the bridge: a process of its own that runs the SDK's server and
    builds the messages, and ``publish`` that hands it each tick.

    The messages' building (~0.7 ms a tick, ~2 ms with the guidance) runs in that process, on
    the other core, not under this process's interpreter lock, where every frame that came
    meanwhile would wait for it (SPEC 7's latency). Here a tick costs its pickling, on a sender
    thread (~0.1 ms); the tick's own thread only appends to a bounded queue.
    """

    def __init__(
        self,
        configs: ConsoleConfigs,
        host: str,
        port: int,
        allows: Callable[[str, str | None], bool] | None = None,
    ) -> None:
        """``allows(path, address)``: the page's access rule, for a bridge reachable from other
        machines (None: this machine only, no token). It is pickled to the bridge's process."""
        self.configs, self.host, self.port, self.allows = configs, host, port, allows
        context = multiprocessing.get_context("spawn")
        self._conn, theirs = context.Pipe()
        self._process = context.Process(
            target=_bridge_main,
            args=(theirs, configs, host, port, allows),
            name="foxglove bridge",
            daemon=True,
        )
        # the ticks not yet sent: a second's worth, then the oldest are dropped (and counted)
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_TICKS)
        self._ready = threading.Event()
        self._stopping = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, name="foxglove sender", daemon=True)
        self._last_image: int | None = None
        self._running = False
        self.dropped = 0
        # the bridge process's figures, when it stopped: its work per tick (s), messages sent
        self.send_s: list[float] = []
        self.published = 0

    def start(self, timeout_s: float = 60.0) -> FoxgloveBridge:
        """Listen (OSError where the port is taken or the address is not this machine's)."""
        self._process.start()
        if not self._conn.poll(timeout_s):
            self._process.kill()
            raise OSError(f"cannot listen on {self.host}:{self.port}: the bridge did not start")
        kind, detail = self._conn.recv()
        if kind != "ready":
            self._process.join(5.0)
            raise OSError(detail)
        self._running = True
        self._sender.start()
        log.info("Foxglove bridge on ws://%s:%d", self.host, self.port)
        return self

    @property
    def pid(self) -> int | None:
        """The bridge process's (the benchmark places it off the console's core)."""
        return self._process.pid

    def publish(self, snapshot: ConsoleSnapshot, reading: SensorReading | None) -> None:
        """The tick to the bridge (nothing before the first sensor frame: no arm to place). The
        tick's thread goes back to the link at once."""
        if not self._running or reading is None:
            return
        image = snapshot.camera_image
        if image is not None and image.index == self._last_image:
            image = None
        elif image is not None:
            self._last_image = image.index
        if len(self._queue) == self._queue.maxlen:  # the bridge is behind: the oldest goes
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("the Foxglove bridge is behind: %d ticks not sent", self.dropped)
        self._queue.append(
            _Tick(time.time_ns(), snapshot.state, reading, snapshot.T_base_camera, image)
        )
        self._ready.set()

    def _send_loop(self) -> None:
        while not self._stopping.is_set():
            if not self._ready.wait(0.5):
                continue
            self._ready.clear()
            while self._queue and not self._stopping.is_set():
                try:
                    self._conn.send(("tick", self._queue.popleft()))
                except (BrokenPipeError, OSError):
                    log.error("the Foxglove bridge's process is gone: the bridge stops")
                    self._running = False
                    return

    def stop(self) -> None:
        if not self._running and not self._process.is_alive():
            return
        self._running = False
        self._stopping.set()
        if self._sender.is_alive():
            self._sender.join(2.0)
        try:
            self._conn.send(("stop", None))
            if self._conn.poll(5.0):
                kind, figures = self._conn.recv()
                if kind == "stopped":
                    self.send_s, self.published = figures["send_s"], figures["published"]
        except (BrokenPipeError, EOFError, OSError):
            pass
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()


def _bridge_main(conn, configs: ConsoleConfigs, host: str, port: int, allows) -> None:
    """The bridge's process: the SDK's server, and each tick from the console built and sent."""
    logging.basicConfig(stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    live = _Live(configs, host, port, allows)
    try:
        live.start()
    except OSError as exc:
        conn.send(("error", str(exc)))
        return
    conn.send(("ready", None))
    send_s: list[float] = []
    try:
        while True:
            kind, payload = conn.recv()
            if kind == "stop":
                break
            began = time.perf_counter()
            try:
                live.send(payload)
            except Exception:  # one bad tick must not end the bridge
                log.exception("the Foxglove bridge could not send a tick")
            if len(send_s) < 1_000_000:
                send_s.append(time.perf_counter() - began)
        conn.send(("stopped", {"send_s": send_s, "published": live.published}))
    except (EOFError, OSError, KeyboardInterrupt):  # the console went
        pass
    finally:
        live.stop()


class _Live:
    """The SDK's server and its channels, and one tick's messages built and logged (the
    bridge's process)."""

    def __init__(
        self,
        configs: ConsoleConfigs,
        host: str,
        port: int,
        allows: Callable[[str, str | None], bool] | None,
    ) -> None:
        self.configs, self.host, self.port, self.allows = configs, host, port, allows
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._server: foxglove.WebSocketServer | None = None
        self._proxy: _TokenProxy | None = None
        self._anchor = WorldAnchor(configs)
        self._showing = PageShowing(configs, time.time_ns())
        self._scene = ShownMessages(configs)
        # a viewer subscribed to these (the SDK's threads add, the tick's take)
        self._wanted: set[str] = set()
        self._wanted_lock = threading.Lock()
        self._last_received_s: float | None = None
        self.published = 0

    def start(self) -> None:
        for t in topic_schemas():
            schema = foxglove.Schema(
                name=t.schema_name, encoding=t.schema_encoding, data=t.schema_data
            )
            self._channels[t.topic] = foxglove.Channel(
                t.topic, schema=schema, message_encoding=t.message_encoding, context=self._context
            )
        image_schema = foxglove.Schema(
            name=CompressedImage.DESCRIPTOR.full_name,
            encoding=encoding.PROTOBUF,
            data=encoding.file_descriptor_set(CompressedImage.DESCRIPTOR.file),
        )
        self._channels[ANNOTATED_IMAGE] = foxglove.Channel(
            ANNOTATED_IMAGE,
            schema=image_schema,
            message_encoding=encoding.PROTOBUF,
            context=self._context,
        )
        proxied = self.allows is not None
        try:
            self._server = foxglove.start_server(
                name="demolition console",
                host="127.0.0.1" if proxied else self.host,
                port=0 if proxied else self.port,
                context=self._context,
                server_listener=_Listener(self._want),
            )
        except RuntimeError as exc:  # the SDK's error for a port in use or a foreign address
            raise OSError(f"cannot listen on {self.host}:{self.port}: {exc}") from None
        if proxied:
            self._proxy = _TokenProxy(self.host, self.port, self._server.port, self.allows)
            try:
                self._proxy.start()
            except OSError as exc:
                self._server.stop()
                raise OSError(f"cannot listen on {self.host}:{self.port}: {exc}") from None
        # the meshes as glTF now, before the first viewer: its models are then a copy
        robot_models(0)
        for name in self.configs.attachments:
            attachment_models(name, 0)

    def stop(self) -> None:
        if self._proxy is not None:
            self._proxy.stop()
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _want(self, topic: str) -> None:
        with self._wanted_lock:
            self._wanted.add(topic)

    def _log(self, topic: str, time_ns: int, message) -> None:
        self._channels[topic].log(serialized(message), log_time=time_ns)
        self.published += 1

    def send(self, tick: _Tick) -> None:
        """One tick's messages built and logged to the SDK."""
        state, reading, time_ns = tick.state, tick.reading, tick.time_ns
        fresh = state.joints_rad is not None and reading.received_s != self._last_received_s
        self._last_received_s = reading.received_s
        T_world_base, T_base_links = self._anchor.place(state, reading.joints.joints_rad, fresh)
        derived = DerivedTick(
            time_ns, reading.joints, state, T_world_base, T_base_links, tick.T_base_camera, fresh
        )
        with self._wanted_lock:
            wanted, self._wanted = self._wanted, set()
        if GUIDANCE_LOG in wanted:  # a new viewer: the stage's words now, not at their change
            self._showing.say_again()
        shown = self._showing.show(derived)
        if MODELS in wanted:  # a new viewer: the scene's models again
            self._log(MODELS, time_ns, robot_models(time_ns))
            self._scene.drawn = None  # and the attachment's, below
        for topic, t, message in self._scene.of(shown):
            self._log(topic, t, message)
        if tick.image is not None:
            message = CompressedImage(
                frame_id=CAMERA_OPTICAL_LINK, format="jpeg", data=tick.image.jpeg
            )
            message.timestamp.FromNanoseconds(time_ns)
            self._log(ANNOTATED_IMAGE, time_ns, message)


class _Listener(ServerListener):
    """The SDK's callbacks (on its threads): a viewer subscribing to a topic sent only on a
    change (the models, the stage's words) wants its current message."""

    def __init__(self, want: Callable[[str], None]) -> None:
        self.want = want

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic in (MODELS, GUIDANCE_LOG):
            self.want(channel.topic)


class _TokenProxy:
    """``host:port`` for other machines: a websocket whose path carries the page's token is
    relayed to the SDK's server on loopback; any other request is refused at the HTTP upgrade."""

    def __init__(
        self, host: str, port: int, inner_port: int, allows: Callable[[str, str | None], bool]
    ) -> None:
        self.host, self.port, self.inner_port, self.allows = host, port, inner_port, allows
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="foxglove proxy", daemon=True
        )
        self._server = None

    def start(self) -> None:
        from websockets.asyncio.server import serve

        async def open_server():
            return await serve(
                self._relay,
                self.host,
                self.port,
                subprotocols=list(SUBPROTOCOLS),
                process_request=self._check,
                max_size=None,
            )

        self._thread.start()
        self._server = asyncio.run_coroutine_threadsafe(open_server(), self._loop).result(10.0)

    def _check(self, connection, request):
        address = connection.remote_address[0] if connection.remote_address else None
        if self.allows(request.path, None if address is None else str(address)):
            return None
        return connection.respond(http.HTTPStatus.FORBIDDEN, "access token required\n")

    async def _relay(self, outer) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed

        protocol = outer.subprotocol or SUBPROTOCOLS[0]
        async with connect(
            f"ws://127.0.0.1:{self.inner_port}/", subprotocols=[protocol], max_size=None
        ) as inner:

            async def pump(source, sink) -> None:
                try:
                    async for message in source:
                        await sink.send(message)
                except ConnectionClosed:
                    pass
                finally:
                    await sink.close()

            await asyncio.gather(pump(outer, inner), pump(inner, outer))

    def stop(self) -> None:
        server = self._server
        if server is not None:

            async def close() -> None:
                server.close()  # the open relays too
                await server.wait_closed()

            try:
                asyncio.run_coroutine_threadsafe(close(), self._loop).result(5.0)
            except (TimeoutError, RuntimeError):  # stopping anyway
                log.warning("the Foxglove proxy did not close within 5 s")
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(2.0)
