"""The live Foxglove bridge (console/foxglove_bridge.py): a client speaking the Foxglove WebSocket
protocol (a raw websocket, as Foxglove Studio connects) gets the console's topics while the demo
recording plays, their schemas advertised, their messages decodable and resolvable in /tf; off
this machine only a client with the page's token is let in."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from foxglove_client import PROTOCOL, listen
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from replaying import free_port, replaying_console
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from console.config import load_console_configs
from console.core.model import JOINT_NAMES
from console.foxglove_bridge import ANNOTATED_IMAGE, FoxgloveBridge
from console.recording import foxglove_view
from console.recording.derive import WORLD
from console.station import Access


def _resolves(frame: str, tree: dict[str, str]) -> bool:
    """Does ``frame`` reach the world through the tree's parents?"""
    for _ in range(len(tree) + 1):
        if frame == WORLD:
            return True
        if frame not in tree:
            return False
        frame = tree[frame]
    return False


@pytest.fixture(scope="module")
def heard(tmp_path_factory):
    """Six seconds of the demo's preparation through a bridge on loopback."""
    configs = load_console_configs()
    port = free_port()
    bridge = FoxgloveBridge(configs, "127.0.0.1", port).start()
    try:
        with replaying_console(tmp_path_factory.mktemp("bridge"), start_s=40.0, publisher=bridge):
            time.sleep(1.0)  # the console's first ticks (and the replay's first frames)
            return listen(f"ws://127.0.0.1:{port}/", 6.0)
    finally:
        bridge.stop()


def test_the_bridge_advertises_the_exports_topics_with_their_schemas(heard):
    channels, _ = heard
    expected = {t.topic: t for t in foxglove_view.topic_schemas()}
    assert set(channels) == set(expected) | {ANNOTATED_IMAGE}
    for topic, schema in expected.items():
        assert channels[topic]["schemaName"] == schema.schema_name
        assert channels[topic]["encoding"] == schema.message_encoding
    assert channels[ANNOTATED_IMAGE]["schemaName"] == "foxglove.CompressedImage"


def test_transforms_and_joints_come_at_the_sensor_rate_and_every_frame_resolves(heard):
    _, received = heard
    tf, joints = received[foxglove_view.TF], received[foxglove_view.JOINT_STATES]
    span_s = (tf[-1][0] - tf[0][0]) / 1e9
    assert span_s > 3.0
    # the demo's link runs at 100 Hz: every frame's tick is published (a few may share a tick)
    assert len(tf) / span_s > 80.0
    assert len(joints) == pytest.approx(len(tf), abs=3)
    times = [t for t, _ in tf]
    assert times == sorted(times)
    last = FrameTransforms.FromString(tf[-1][1])
    tree = {t.child_frame_id: t.parent_frame_id for t in last.transforms}
    for frame in tree:
        assert _resolves(frame, tree), frame
    state = JointStates.FromString(joints[-1][1])
    assert [j.name for j in state.joints] == list(JOINT_NAMES)
    assert all(np.isfinite(j.position) for j in state.joints)


def test_a_new_viewer_gets_the_models_and_the_guidance_at_the_panels_rate(heard):
    _, received = heard
    models = [SceneUpdate.FromString(data) for _, data in received[foxglove_view.MODELS]]
    ids = {e.id for update in models for e in update.entities}
    assert "model/base_link" in ids  # the robot's, sent when this viewer subscribed
    assert any(e.endswith("_tee") for e in ids)  # and the attachment the console draws
    assert all(m.data for u in models for e in u.entities for m in e.models)
    guidance = received[foxglove_view.GUIDANCE]
    span_s = (guidance[-1][0] - guidance[0][0]) / 1e9
    assert 7.0 < (len(guidance) - 1) / span_s < 12.0  # the panel's 10 Hz
    last = SceneUpdate.FromString(guidance[-1][1])
    assert "guidance/wireframe" in {e.id for e in last.entities}
    numbers = json.loads(received[foxglove_view.GUIDANCE_NUMBERS][-1][1])
    assert numbers["stage"] and numbers["instruction"]


def test_the_camera_image_with_its_guidance_is_published_once_per_frame(heard):
    _, received = heard
    images = received[ANNOTATED_IMAGE]
    assert len(images) >= 3
    image = CompressedImage.FromString(images[-1][1])
    assert image.format == "jpeg" and image.data[:2] == b"\xff\xd8"
    assert image.frame_id == "camera_optical"


def test_off_this_machine_only_a_client_with_the_pages_token_is_let_in():
    """The proxy's rule is the page's (console.station.Access): checked at the HTTP upgrade, so
    a client without the token gets a 403 and not one byte of data."""
    configs = load_console_configs()
    access = Access("s3cret-token")
    port = free_port()
    bridge = FoxgloveBridge(configs, "127.0.0.1", port, access.allows).start()
    try:
        for path in ("/", "/?token=wrong", "/access/wrong"):
            with pytest.raises(InvalidStatus) as refused:
                with connect(f"ws://127.0.0.1:{port}{path}", subprotocols=[PROTOCOL]):
                    pass
            assert refused.value.response.status_code == 403
        url = f"ws://127.0.0.1:{port}{access.websocket_path}"
        with connect(url, subprotocols=[PROTOCOL], open_timeout=10) as ws:
            info = json.loads(ws.recv(timeout=5))
            assert info["op"] == "serverInfo" and info["name"] == "demolition console"
    finally:
        bridge.stop()


def test_the_command_refuses_a_bridge_port_it_cannot_use(tmp_path):
    port = free_port()
    same = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "demo",
            "--port",
            str(port),
            "--foxglove-port",
            str(port),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert same.returncode == 2
    assert "--foxglove-port must differ from --port" in same.stderr
    assert "Traceback" not in same.stderr


def test_a_viewer_joining_mid_change_gets_the_stages_words_at_once(heard):
    """The stage log is sent when the words change; a viewer that subscribes later gets the
    current words at the next tick, not at the next change."""
    _, received = heard
    first_tf = received[foxglove_view.TF][0][0]
    said = received[foxglove_view.GUIDANCE_LOG]
    assert said and said[0][0] - first_tf < 0.5e9


def test_the_command_refuses_a_bridge_port_in_use():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        run = subprocess.run(
            [
                sys.executable,
                "-m",
                "console",
                "demo",
                "--port",
                str(free_port()),
                "--foxglove-port",
                str(port),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 2, run.stderr
    assert f"127.0.0.1:{port}" in run.stderr and "Traceback" not in run.stderr
