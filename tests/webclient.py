"""A browser's side of donkeycar's web controller: its websockets, on a free loopback port."""

import json
import socket
import time


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def connect(port: int, path: str, timeout: float = 30.0, proc=None):
    """A websocket to ``ws://127.0.0.1:<port><path>`` once the server is up; ``proc``: the
    server's process, whose exit ends the wait (with its stderr)."""
    from websockets.sync.client import connect as ws_connect

    deadline = time.monotonic() + timeout
    while True:
        try:
            return ws_connect(f"ws://127.0.0.1:{port}{path}", open_timeout=2)
        except OSError:
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"the server exited {proc.returncode}: "
                                     f"{proc.stderr.read()[-2000:]}") from None
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def send(ws, **message) -> None:
    ws.send(json.dumps(message))
