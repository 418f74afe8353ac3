"""`flowodom live --view`: a WebSocket client on 127.0.0.1 speaking the Foxglove protocol
(advertise, subscribe) receives the pose and state channels, and their numbers are the
trajectory's."""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from flowodom import build_config, read_trajectory
from flowodom.live import Pipeline, ReplaySource, TrajectoryFile
from flowodom.live.view import FoxgloveView
from mavlink_sender import rover_log

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's server (the protocol of foxglove.websocket.v1)
OP_MESSAGE_DATA = 0x01  # binary: opcode, subscription id (u32), log time (u64 ns), payload


def subscribe(ws: ClientConnection, topics: tuple[str, ...]) -> dict[str, int]:
    """Wait for `topics` to be advertised (after serverInfo) and subscribe to them: topic ->
    subscription id."""
    channels: dict[str, int] = {}
    for _ in range(50):
        if all(t in channels for t in topics):
            break
        frame = ws.recv(timeout=10)
        if isinstance(frame, str) and (msg := json.loads(frame)).get("op") == "advertise":
            channels.update({c["topic"]: int(c["id"]) for c in msg["channels"]})
    subs = {t: k + 1 for k, t in enumerate(topics)}
    ws.send(
        json.dumps(
            {
                "op": "subscribe",
                "subscriptions": [{"id": subs[t], "channelId": channels[t]} for t in topics],
            }
        )
    )
    return subs


def receive(ws: ClientConnection, into: dict[int, list[tuple[int, bytes]]]) -> None:
    """Keep every message (subscription id -> [(log time ns, payload)]) until the socket
    closes."""
    try:
        for frame in ws:
            if isinstance(frame, bytes) and frame[0] == OP_MESSAGE_DATA:
                sub, ns = struct.unpack_from("<IQ", frame, 1)
                into.setdefault(sub, []).append((ns, frame[13:]))
    except ConnectionClosed:
        pass


@pytest.fixture(scope="module")
def log() -> Any:
    return rover_log(10.0)


def test_a_foxglove_client_receives_the_pose_and_state_of_the_trajectory(
    log: Any, tmp_path: Path
) -> None:
    cfg = build_config(log.meta)
    view = FoxgloveView(cfg["live"]["view_rate_hz"], host="127.0.0.1", port=0)
    assert view.port
    messages: dict[int, list[tuple[int, bytes]]] = {}
    uri = f"ws://127.0.0.1:{view.port}"
    with connect(uri, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        subs = subscribe(ws, ("/flowodom/state", "/flowodom/pose"))
        reader = threading.Thread(target=receive, args=(ws, messages), daemon=True)
        reader.start()
        out = tmp_path / "live.csv"
        # 5x real time: about 125 messages a second reach the client, which the server's
        # per-client queue never has to drop.
        src = ReplaySource(log, cfg, rate=5.0)
        try:
            summary = Pipeline(src, [TrajectoryFile(out, "csv", 0.5), view], cfg).run()
        finally:
            view.close()  # also when the pipeline failed
        published = view.published
        for _ in range(50):  # the last messages may still be on their way
            if len(messages.get(subs["/flowodom/state"], [])) >= published:
                break
            time.sleep(0.1)
    reader.join(timeout=5)
    traj = read_trajectory(out)
    assert summary.poses == len(traj) > 500
    # At most one message per 1/30 s (live.view_rate_hz), on the flow's 10 ms grid: every 40 ms.
    step = np.ceil((1.0 / 30.0) / np.median(np.diff(traj.t)) - 1e-9) * np.median(np.diff(traj.t))
    assert abs(published - (traj.t[-1] - traj.t[0]) / step) <= 2
    state = messages[subs["/flowodom/state"]]
    pose = messages[subs["/flowodom/pose"]]
    assert len(state) == len(pose) == published
    index = {round(t * 1e9): k for k, t in enumerate(traj.t)}
    for ns, payload in state:
        values = json.loads(payload)
        k = index[ns]
        assert values["t"] == pytest.approx(traj.t[k], abs=1e-9)
        np.testing.assert_allclose(
            [values["x"], values["y"], values["z"]], traj.position[k], rtol=0, atol=1e-9
        )
        # The file keeps the covariance to 7 significant digits (float32).
        assert values["sigma_x"] == pytest.approx(np.sqrt(traj.cov[k, 0, 0]), rel=1e-6)
    assert [ns for ns, _ in pose] == [ns for ns, _ in state]
