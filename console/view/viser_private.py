"""viser's private API, used here and nowhere else, with a check of the version it was tested on.

Three things the console needs that viser's public API does not give:

- sending an image that is already JPEG (the camera's work encodes it, in its
  own process): the public ``image`` setter takes pixels and would encode
  them again in the console's process, on the interpreter lock the sensor
  tick needs;
- a ViserUrdf's joints with their scene nodes, to pose only the movable
  joints per tick (``update_cfg`` re-poses every joint, ~2 ms a call);
- a ViserUrdf's mesh nodes, to hide the live robot's meshes but not the
  frames hung on its links;
- the address a page connects from: the station's own pages may become the
  operator without a code (console/station.py);
- the ids of GUI elements and every GUI update a page sends, to log a page
  that sends updates for another page's controls;
- a page's canvas shape before its first camera message (the public handle
  asserts then), to frame its views for its shape;
- the page id of a panel's tab, for a page's style sheet to size the camera window as a share
  of that page (viser places panels in pixels, and a page's CSS pixels are not known here);
- posing a scene node without the setter's casts and np.allclose (~30 us a
  call on this machine, a dozen nodes on every 100 Hz tick): the caller has
  already found that the pose changed.

Each has a fallback or an equivalence test (tests/test_view_geometry.py),
and the versions tested are pinned in pyproject.toml.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from importlib.metadata import version
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the check runs before the server starts: it must not wait for trimesh
    import viser
    from viser.extras import ViserUrdf

TESTED_VISER = ((1, 1, 1), (1, 2, 0))  # at least the first, below the second


class ViserVersionError(RuntimeError):
    """The installed viser is not one this console was tested with."""


def check_viser_version(installed: str | None = None) -> None:
    """Raise ViserVersionError, saying which versions work, unless the installed viser is one."""
    text = installed or version("viser")
    try:
        found = tuple(int(part) for part in text.split(".")[:3])
    except ValueError:
        found = ()
    low, high = TESTED_VISER
    if not low <= found < high:
        raise ViserVersionError(
            f"viser {text} is installed; this console is tested with viser >= "
            f"{'.'.join(map(str, low))}, < {'.'.join(map(str, high))} (scripts/install.sh "
            "installs it)"
        )


def set_jpeg(handle: viser.GuiImageHandle, jpeg: bytes) -> None:
    """Show an encoded JPEG in an image handle made with ``format="jpeg"``, as it is: the image
    props' ``_data`` is what the ``image`` setter itself stores after encoding."""
    handle._data = jpeg


def joint_frames(urdf: ViserUrdf) -> list[tuple[object, viser.SceneNodeHandle]] | None:
    """(yourdfpy joint, the scene node of its child frame) for every joint; None where this
    viser keeps them otherwise."""
    joints = getattr(urdf, "_joint_map_values", None)
    frames = getattr(urdf, "_joint_frames", None)
    if joints is None or frames is None or len(joints) != len(frames):
        return None
    return list(zip(joints, frames))


def mesh_nodes(urdf: ViserUrdf) -> list[viser.SceneNodeHandle] | None:
    """The scene nodes of a ViserUrdf's visual meshes; None where this viser keeps them
    otherwise."""
    meshes = getattr(urdf, "_meshes", None)
    return list(meshes) if meshes else None


def client_address(server: viser.ViserServer, client_id: int) -> str | None:
    """The IP address a page's websocket comes from; None where this viser keeps its
    connections otherwise (or the page has gone)."""
    connections = getattr(getattr(server, "_websock_server", None), "_live_connections", None)
    connection = None if connections is None else connections.get(client_id)
    address = getattr(connection, "remote_address", None)
    return None if not address else str(address[0])


def pane_id(tab: object) -> str | None:
    """The id a panel's tab has in the page (its ``data-dock-tab`` attribute): the tab's
    container id; None where this viser keeps it otherwise."""
    value = getattr(tab, "_id", None)
    return value if isinstance(value, str) else None


def gui_uuid(handle: object) -> str:
    """The id viser's messages name a GUI element by."""
    return handle._impl.uuid  # type: ignore[attr-defined]


def on_gui_update(server: viser.ViserServer, callback: Callable[[int, str], None]) -> None:
    """``callback(client_id, uuid)`` for every GUI update any page sends, before viser routes it
    (a page can only change its own elements and the server's: this sees the others too)."""
    from viser import _messages

    server._websock_server.register_handler(
        _messages.GuiUpdateMessage,
        lambda client_id, message: callback(int(client_id), str(message.uuid)),
    )


@contextlib.contextmanager
def refusing_handshakes(allow: Callable[[str, str | None], bool] | None):
    """While a ViserServer is made: its websocket server answers an upgrade that ``allow(path,
    address)`` refuses with HTTP 403, before any handshake (viser builds its server inside its
    constructor, with no hook of its own). Without this a refused page's websocket opened and was
    closed at once (guard_connections), and its client, reconnecting every second, showed
    "Connected" in between. ``None``: nothing refused."""
    if allow is None:
        yield
        return
    import http
    import inspect

    import websockets.asyncio.server as websocket_server

    original = websocket_server.serve

    def serve(*args, process_request=None, **kwargs):
        async def guarded(connection, request):
            if request.headers.get("Upgrade", "").lower() == "websocket":
                peer = connection.remote_address
                if not allow(request.path, None if not peer else str(peer[0])):
                    return connection.respond(http.HTTPStatus.FORBIDDEN, "access token required\n")
            if process_request is None:
                return None
            answer = process_request(connection, request)
            return await answer if inspect.isawaitable(answer) else answer

        return original(*args, process_request=guarded, **kwargs)

    websocket_server.serve = serve
    try:
        yield
    finally:
        websocket_server.serve = original


def guard_connections(server: viser.ViserServer, allow: Callable[[str, str | None], bool]) -> None:
    """Close every websocket ``allow(path, address)`` refuses, before anything is sent on it: the
    check runs among viser's own connection callbacks, which it awaits before it starts sending
    (public viser sees a page only once it has had the whole scene)."""
    infra = server._websock_server

    async def check(connection_handle) -> None:
        connection = infra._live_connections.get(connection_handle.client_id)
        if connection is None:
            return
        address = connection.remote_address[0] if connection.remote_address else None
        if not allow(connection.request.path, None if address is None else str(address)):
            await connection.close(1008, "access token required")

    infra.on_client_connect(check)


def page_aspect(client: viser.ClientHandle) -> float | None:
    """The page's 3D canvas shape, width / height, as its last camera message said (None: no
    camera message yet; the public ``client.camera.aspect`` asserts then). Only the shape: the
    sizes viser reports are its drawing buffer's, scaled by the device pixel ratio and by its
    own resolution scaling."""
    state = getattr(client.camera, "_state", None)
    if state is None or getattr(state, "update_timestamp", 0.0) == 0.0:
        return None
    width, height = int(state.image_width), int(state.image_height)
    return width / height if width > 0 and height > 0 else None


def resend_value(handle: object) -> None:
    """Send a GUI input's value to its page again, even though the server's copy has not changed
    (viser's setter sends only changes): a page whose own change never reached the server shows
    a value the server does not have, and this puts the server's back on it."""
    from viser._messages import GuiUpdateMessage

    impl = handle._impl  # type: ignore[attr-defined]
    impl.gui_api._websock_interface.queue_message(
        GuiUpdateMessage(impl.uuid, {"value": impl.value})
    )


def set_orientation(handle: viser.SceneNodeHandle, wxyz: tuple[float, float, float, float]) -> None:
    """``handle.wxyz = wxyz`` for a unit quaternion of four floats that differs from the node's:
    the value stored and the message queued are the setter's own, without its casts and
    np.allclose (the setter where this viser keeps them otherwise)."""
    _set_pose(handle, "wxyz", wxyz, "SetOrientationMessage")


def set_position(handle: viser.SceneNodeHandle, position: tuple[float, float, float]) -> None:
    """``handle.position = position`` for three floats that differ from the node's (see
    :func:`set_orientation`)."""
    _set_pose(handle, "position", position, "SetPositionMessage")


def _set_pose(handle, name: str, value: tuple[float, ...], message: str) -> None:
    from viser import _messages

    impl = getattr(handle, "_impl", None)
    make = getattr(_messages, message, None)
    queue = getattr(getattr(impl, "api", None), "_queue_scene_message", None)
    stored = getattr(impl, name, None)
    if make is None or queue is None or getattr(impl, "removed", True) or stored is None:
        setattr(handle, name, value)  # the public setter (and its error for a removed node)
        return
    stored[:] = value
    queue(make(impl.name, value))
