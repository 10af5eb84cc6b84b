"""Who controls the change (console/station.py): the first page from the station, or the page
with the operator code; every other page is an observer, and their controls are refused."""

import pytest

from console.station import Role, Station, is_loopback, new_operator_code


def test_the_first_page_from_the_station_is_the_operator():
    station = Station("1234")
    assert station.connected(1, "192.168.0.7") is Role.OBSERVER  # off the station: no
    assert station.connected(2, "127.0.0.1") is Role.OPERATOR
    assert station.connected(3, "::1") is Role.OBSERVER  # a second screen of the station
    assert station.operator == 2 and station.role(3) is Role.OBSERVER


def test_control_is_taken_with_the_code_and_handed_back():
    station = Station("1234")
    station.connected(1, "127.0.0.1")
    station.connected(2, "10.0.0.9")
    with pytest.raises(PermissionError, match="wrong operator code"):
        station.take_control(2, "9999")
    assert station.operator == 1
    assert station.take_control(2, " 1234 ") == 1  # the page that was the operator, to be told
    assert station.role(1) is Role.OBSERVER and station.role(2) is Role.OPERATOR
    assert not station.hand_back(1)  # only the operator hands back
    assert station.hand_back(2) and station.operator is None
    with pytest.raises(PermissionError, match="not connected"):
        station.take_control(7, "1234")


def test_only_the_operator_changes_the_session(caplog):
    station = Station("1234")
    station.connected(1, "127.0.0.1")
    station.connected(2, "127.0.0.1")
    assert station.allows(1, "a new change")
    assert not station.allows(2, "a new change") and not station.allows(None, "a seek")
    assert "ignored a new change from page 2" in caplog.text


def test_a_closed_operator_page_leaves_no_operator_until_the_station_connects_again():
    station = Station("1234")
    station.connected(1, "127.0.0.1")
    station.connected(2, "10.0.0.9")
    station.disconnected(1)
    assert station.operator is None and not station.allows(2, "a seek")
    assert station.connected(3, "127.0.0.1") is Role.OPERATOR  # the operator's page, reloaded


def test_codes_and_addresses():
    codes = {new_operator_code() for _ in range(50)}
    assert all(len(c) == 6 and c.isdigit() for c in codes) and len(codes) > 40
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("127.8.9.1")
    assert not is_loopback("10.0.0.1") and not is_loopback(None) and not is_loopback("host")


def test_a_websocket_without_the_token_is_refused_at_its_handshake():
    """A page without the access token gets HTTP 403 at its websocket's handshake: it never
    opens, so its client never shows "Connected" (it used to open and be closed at once, and the
    client, reconnecting every second, showed "Connected" in between); with the token it opens.
    The page's own HTTP (viser's files) is served as before."""
    import urllib.request

    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from console.station import Access
    from console.view.viser_private import refusing_handshakes

    access = Access("k3Jx-test")
    with refusing_handshakes(access.allows):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        port = server.get_port()
        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://127.0.0.1:{port}/", subprotocols=["viser-v1"], open_timeout=5)
        assert refused.value.response.status_code == 403
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{port}/access/wrong", open_timeout=5)
        url = f"ws://127.0.0.1:{port}{access.websocket_path}"
        with connect(url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5) as ws:
            assert ws.protocol.state.name == "OPEN"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as page:
            assert page.status == 200
    finally:
        server.stop()
    # made outside the context, a server refuses nothing at the handshake
    import websockets.asyncio.server as websocket_server

    assert websocket_server.serve.__module__ == "websockets.asyncio.server"
