"""The viewer refuses foreign origins and hosts: a web page in the user's browser must not
read the scene, press buttons or make the server write files (web/origin.py)."""

from __future__ import annotations

import base64
import os
import socket

import pytest
import websockets.exceptions
import websockets.sync.client
from test_web import CLIP, free_port, make_motion

from web.origin import refusal

PROTOCOL = "viser-v1.1.1"


def _raw(port: int, headers: dict[str, str], websocket: bool = False) -> int:
    """The status code of a hand-written HTTP request (any Host and Origin)."""
    lines = ["GET / HTTP/1.1"] + [f"{k}: {v}" for k, v in headers.items()]
    if websocket:
        key = base64.b64encode(os.urandom(16)).decode()
        lines += [
            "Upgrade: websocket",
            "Connection: Upgrade",
            f"Sec-WebSocket-Key: {key}",
            "Sec-WebSocket-Version: 13",
            f"Sec-WebSocket-Protocol: {PROTOCOL}",
        ]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        status = s.recv(4096).split(b"\r\n", 1)[0]
    return int(status.split()[1])


@pytest.fixture
def viewer(tmp_path):
    from web.app import ViewerApp

    make_motion().save(tmp_path / "motions" / f"{CLIP}.npz")
    app = ViewerApp(
        [tmp_path / "motions"],
        port=free_port(),
        test_mode=True,
        verbose=False,
        export_dir=tmp_path / "exports",
    )
    app.start()
    assert app.wait_loaded(120)
    try:
        yield app
    finally:
        app.stop()


def test_a_foreign_origin_websocket_gets_nothing(viewer):
    port = viewer.server.get_port()
    url = f"ws://127.0.0.1:{port}"
    for origin in (
        "http://evil.example",
        f"http://evil.example:{port}",
        "null",
        "http://127.0.0.1:1",
    ):
        with pytest.raises(websockets.exceptions.InvalidStatus) as info:
            websockets.sync.client.connect(
                url, origin=origin, subprotocols=[PROTOCOL], open_timeout=10
            )
        assert info.value.response.status_code == 403
    assert viewer.server.get_clients() == {}
    # the viewer's own page connects and receives the scene
    own = f"http://127.0.0.1:{port}"
    with websockets.sync.client.connect(
        url, origin=own, subprotocols=[PROTOCOL], open_timeout=10, max_size=None
    ) as ws:
        assert len(ws.recv(timeout=10)) > 0
    # so does a client that is no browser (no Origin; a web page cannot send none)
    with websockets.sync.client.connect(
        url, subprotocols=[PROTOCOL], open_timeout=10, max_size=None
    ) as ws:
        assert len(ws.recv(timeout=10)) > 0
    assert not (viewer.options.export_dir).exists()  # nothing was written by anyone


def test_dns_rebinding_and_foreign_http_requests_are_refused(viewer):
    port = viewer.server.get_port()
    own = f"127.0.0.1:{port}"
    assert _raw(port, {"Host": own}) == 200
    assert _raw(port, {"Host": f"localhost:{port}", "Origin": f"http://localhost:{port}"}) == 200
    # a rebinding attacker's name resolving to 127.0.0.1: Host and Origin are theirs
    evil = f"evil.example:{port}"
    assert _raw(port, {"Host": evil}) == 403
    assert _raw(port, {"Host": evil, "Origin": f"http://{evil}"}, websocket=True) == 403
    assert _raw(port, {"Host": own, "Origin": "http://evil.example"}) == 403
    assert _raw(port, {"Host": own, "Sec-Fetch-Site": "cross-site"}) == 403
    assert _raw(port, {"Host": own, "Origin": f"http://{own}"}, websocket=True) == 101
    assert _raw(port, {"Host": own, "Origin": "http://evil.example"}, websocket=True) == 403


@pytest.mark.parametrize(
    ("headers", "ok"),
    [
        ({"Host": "127.0.0.1:8080"}, True),
        ({"Host": "[::1]:8080", "Origin": "http://[::1]:8080"}, True),
        ({"Host": "10.0.0.5:8080", "Origin": "http://10.0.0.5:8080"}, True),
        ({"Host": "myhost:8080", "Origin": "http://myhost:8080"}, True),
        ({"Host": "127.0.0.1:8081"}, False),
        ({"Host": "127.0.0.1:8080", "Origin": "https://127.0.0.1:9"}, False),
        ({"Host": "127.0.0.1:8080", "Origin": "file://"}, False),
        ({"Host": "attacker.test:8080"}, False),
        ({}, False),
    ],
)
def test_refusal_rules(headers, ok):
    assert (refusal(headers, 8080, {"myhost"}) is None) == ok
