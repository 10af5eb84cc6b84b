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

The work per tick is the derived messages' building (~0.4 ms; with the guidance, at 10 Hz,
~1 ms), on the bridge's own thread from a queue the tick fills after its page update is sent;
the SDK sends them on its threads. The benchmark's ``foxglove_bridge`` row measures both.
"""

from __future__ import annotations

import asyncio
import collections
import http
import logging
import threading
import time
from collections.abc import Callable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from console.config import ConsoleConfigs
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
from console.snapshot import ConsoleSnapshot

log = logging.getLogger(__name__)

ANNOTATED_IMAGE = "/camera/annotated"
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
QUEUE_TICKS = 100  # a second of the link's 100 Hz


class FoxgloveBridge:
    """One SDK server and its channels; ``publish`` each tick's snapshot (the tick's thread)."""

    def __init__(
        self,
        configs: ConsoleConfigs,
        host: str,
        port: int,
        allows: Callable[[str, str | None], bool] | None = None,
    ) -> None:
        """``allows(path, address)``: the page's access rule, for a bridge reachable from other
        machines (None: this machine only, no token)."""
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
        self._last_image: int | None = None
        self.published = 0  # messages, for the tests and the benchmark
        # the ticks not yet sent: a second's worth, then the oldest are dropped (and counted)
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_TICKS)
        self._ready = threading.Event()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove bridge", daemon=True)
        self.dropped = 0

    def start(self) -> FoxgloveBridge:
        """Listen (OSError where the port is taken or the address is not this machine's)."""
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
            except OSError:
                self._server.stop()
                raise
        # the meshes as glTF now, off the tick: the first viewer's models are then a copy
        threading.Thread(target=self._warm_models, name="foxglove models", daemon=True).start()
        self._thread.start()
        log.info("Foxglove bridge on ws://%s:%d", self.host, self.port)
        return self

    def _warm_models(self) -> None:
        try:
            robot_models(0)
            for name in self.configs.attachments:
                attachment_models(name, 0)
        except Exception:  # the bridge still runs; the models are then built when asked for
            log.exception("the Foxglove bridge could not prepare the models")

    def stop(self) -> None:
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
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

    def publish(self, snapshot: ConsoleSnapshot, reading: SensorReading | None) -> None:
        """The tick to the bridge's thread, which builds and sends its messages (nothing before
        the first sensor frame: no arm to place). The tick's thread goes back to the link at
        once: a frame that comes meanwhile waits for the interpreter's switch (1 ms), not for a
        tick's messages."""
        if self._server is None or reading is None:
            return
        if len(self._queue) == self._queue.maxlen:  # the thread is behind: the oldest goes
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("the Foxglove bridge is behind: %d ticks not sent", self.dropped)
        self._queue.append((time.time_ns(), snapshot, reading))
        self._ready.set()

    def _run(self) -> None:
        while not self._stopping.is_set():
            if not self._ready.wait(0.5):
                continue
            self._ready.clear()
            while self._queue:
                try:
                    self.send(*self._queue.popleft())
                except Exception:  # one bad tick must not end the bridge
                    log.exception("the Foxglove bridge could not send a tick")

    def send(self, time_ns: int, snapshot: ConsoleSnapshot, reading: SensorReading) -> None:
        """One tick's messages built and logged to the SDK (the bridge's thread)."""
        state = snapshot.state
        fresh = state.joints_rad is not None and reading.received_s != self._last_received_s
        self._last_received_s = reading.received_s
        T_world_base, T_base_links = self._anchor.place(state, reading.joints.joints_rad, fresh)
        tick = DerivedTick(
            time_ns,
            reading.joints,
            state,
            T_world_base,
            T_base_links,
            snapshot.T_base_camera,
            fresh,
        )
        with self._wanted_lock:
            wanted, self._wanted = self._wanted, set()
        if GUIDANCE_LOG in wanted:  # a new viewer: the stage's words now, not at their change
            self._showing.say_again()
        shown = self._showing.show(tick)
        if MODELS in wanted:  # a new viewer: the scene's models again
            self._log(MODELS, time_ns, robot_models(time_ns))
            self._scene.drawn = None  # and the attachment's, below
        for topic, t, message in self._scene.of(shown):
            self._log(topic, t, message)
        image = snapshot.camera_image
        if image is not None and image.index != self._last_image:
            self._last_image = image.index
            message = CompressedImage(frame_id=CAMERA_OPTICAL_LINK, format="jpeg", data=image.jpeg)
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
