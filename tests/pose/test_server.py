"""The pose server (smashg_torch.pose.server) and its client backend (smashg_torch.pose.remote), over
loopback on ephemeral ports: answers equal to the local backend, pipelining from several
clients, bad clients dropped while the others are served, the token, health (the command line:
tests/commands/test_serve_command.py)."""
import json
import os
import socket
import struct
import threading
import time

import cv2
import numpy as np
import pytest
from conftest import FIXTURES, read_message
from support.videos import moving_photo_frames

from smashg_torch.errors import ConfigError
from smashg_torch.pose import MediaPipeHands, create_backend
from smashg_torch.pose.remote import RemoteError, RemoteHands, encode_image, parse_address
from smashg_torch.pose.server import ServerThread, image_dimensions
from smashg_torch.pose.wire import AUTH, ERROR, ESTIMATE, FLAG_CLOSE, HEADER, HEALTH, HEALTH_REPLY, MAGIC, RESULT, pack

PHOTO = FIXTURES / "handSrc.jpg"
READ_TIMEOUT = 1.5


@pytest.fixture(scope="module")
def frames():
    photo = cv2.imread(str(PHOTO))
    return moving_photo_frames(photo, 8)[::2] + [np.full((240, 320, 3), 90, np.uint8)]  # 4 hands and no hand


@pytest.fixture(scope="module")
def local(frames):
    est = MediaPipeHands("full", providers=["CPUExecutionProvider"], num_threads=1)
    return [est.estimate(f) for f in frames]


@pytest.fixture(scope="module")
def server():
    with ServerThread(workers=2, threads=1, read_timeout=READ_TIMEOUT, max_in_flight=8) as srv:
        yield srv


@pytest.fixture(scope="module")
def token_server():
    with ServerThread(workers=1, threads=1, token="s3cret", max_clients=3, read_timeout=READ_TIMEOUT) as srv:
        yield srv


def assert_same(remote, local_result):
    if local_result is None:
        assert remote is None
        return
    assert remote is not None
    assert np.abs(remote.image_landmarks - local_result.image_landmarks).max() < 1e-3
    assert np.abs(remote.world_landmarks - local_result.world_landmarks).max() < 1e-3
    assert remote.presence == pytest.approx(local_result.presence, abs=1e-3)
    assert remote.handedness == pytest.approx(local_result.handedness, abs=1e-3)
    assert remote.image_size == local_result.image_size


def good_client_works(srv, frames, local, **kwargs):
    with RemoteHands(srv.server, encoding="png", timeout=30, **kwargs) as c:
        assert_same(c.estimate(frames[0]), local[0])


# --- raw sockets for the misbehaving clients ---------------------------------------------------------
def raw(srv) -> socket.socket:
    s = socket.create_connection(srv.address, timeout=10)
    s.settimeout(10)
    return s


def closed_by_server(s) -> bool:
    try:
        return s.recv(1) == b""
    except ConnectionResetError:
        return True


# --- tests ---------------------------------------------------------------------------------------
def test_health(server):
    with RemoteHands(server.server) as c:
        h = c.health()
    assert h["status"] == "ok" and h["model"] == "full" and h["workers"] == 2 and h["auth"] is False
    assert h["version"] == 1 and h["max_bytes"] > 0 and h["clients"] >= 1
    s = raw(server)  # the raw message
    s.sendall(pack(HEALTH, 77))
    msg_type, _, rid, body = read_message(s)
    assert (msg_type, rid, body["status"]) == (HEALTH_REPLY, 77, "ok")
    s.close()


def test_four_pipelined_clients_get_the_local_answers(server, frames, local):
    errors, done = [], []

    def client(k):
        try:
            with RemoteHands(server.server, encoding="png", timeout=60, max_in_flight=8) as c:
                order = [(k + i) % len(frames) for i in range(len(frames))] * 2  # every frame twice, shifted per client
                futures = [c.submit(frames[i]) for i in order]  # all in flight before the first answer is read
                for i, f in zip(order, futures):
                    assert_same(f.result(60), local[i])
                # the ordered generator gives the same
                for i, r in zip(order, c.estimate_many(frames[i] for i in order)):
                    assert_same(r, local[i])
            done.append(k)
        except BaseException as exc:  # reported in the main thread
            errors.append(exc)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    latencies = []
    with RemoteHands(server.server) as probe:  # the event loop answers while the workers are busy
        while any(t.is_alive() for t in threads) and len(latencies) < 20:
            t0 = time.perf_counter()
            probe.health()
            latencies.append(time.perf_counter() - t0)
            time.sleep(0.05)
    for t in threads:
        t.join(120)
    assert not errors, errors[0]
    assert max(latencies) < 1.5, latencies
    assert sorted(done) == [0, 1, 2, 3]
    assert server.pose_server.stats["peak_in_flight"] >= 4  # requests were really pipelined


def test_tracking_over_the_wire_matches_local_tracking(server, frames):
    video = frames[:4]
    tracker = MediaPipeHands("full", tracking=True, providers=["CPUExecutionProvider"], num_threads=1)
    expected = [tracker.estimate(f) for f in video]
    with RemoteHands(server.server, encoding="png", tracking=True) as c:
        got = list(c.estimate_many(video))
        assert [r.tracked for r in got] == [False, True, True, True]
        for r, e in zip(got, expected):
            assert_same(r, e)
        c.reset()  # the next frame is detected again
        assert c.estimate(video[0]).tracked is False


def _garbage(s):
    s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + os.urandom(64))


def _oversize(s):
    s.sendall(struct.pack(">4sBBHII", MAGIC, 1, ESTIMATE, 0, 5, 2 ** 31))


def _half_header_then_close(s):
    s.sendall(pack(ESTIMATE, 1, b"x" * 100)[:7])


def _half_frame_then_close(s):
    s.sendall(pack(ESTIMATE, 1, encode_image(cv2.imread(str(PHOTO))))[:3000])


def _close_with_requests_in_flight(s):
    data = encode_image(cv2.imread(str(PHOTO)))
    s.sendall(b"".join(pack(ESTIMATE, i, data) for i in range(1, 9)))


@pytest.mark.parametrize("misbehave,expect", [
    (_garbage, "bad_magic"), (_oversize, "too_large"), (_half_header_then_close, None), (_half_frame_then_close, None),
    (_close_with_requests_in_flight, None),
])
def test_bad_clients_are_dropped_and_the_server_keeps_serving(server, frames, local, misbehave, expect):
    s = raw(server)
    misbehave(s)
    if expect is not None:
        msg_type, flags, _, body = read_message(s)
        assert msg_type == ERROR and body["code"] == expect and flags & FLAG_CLOSE
        assert closed_by_server(s)
    s.close()
    good_client_works(server, frames, local)


def test_stalled_half_frame_times_out_while_others_are_served(server, frames, local):
    s = raw(server)
    s.sendall(pack(ESTIMATE, 3, b"\xff\xd8" + b"\0" * 5000)[:2000])  # half a frame, then silence
    t0 = time.monotonic()
    good_client_works(server, frames, local)  # served meanwhile
    msg_type, flags, _, body = read_message(s)
    assert msg_type == ERROR and body["code"] == "timeout" and flags & FLAG_CLOSE
    assert READ_TIMEOUT * 0.5 < time.monotonic() - t0 < READ_TIMEOUT + 5
    assert closed_by_server(s)
    s.close()


def test_bad_image_and_unknown_type_keep_the_connection(server, frames, local):
    s = raw(server)
    s.sendall(pack(ESTIMATE, 10, b"\x89PNG\r\n\x1a\n" + b"\0" * 40))  # a PNG signature, then nonsense
    s.sendall(pack(ESTIMATE, 11, b"just some text"))
    s.sendall(pack(42, 12))
    huge = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 100000, 100000) + b"\0" * 5
    s.sendall(pack(ESTIMATE, 13, huge))  # a decompression bomb's header: refused before decoding
    answers = {}
    for _ in range(4):
        msg_type, flags, rid, body = read_message(s)
        assert msg_type == ERROR and not flags & FLAG_CLOSE
        answers[rid] = body
    assert {r: a["code"] for r, a in answers.items()} == {10: "bad_image", 11: "bad_image", 12: "bad_request", 13: "bad_image"}
    assert "100000x100000" in answers[13]["error"]
    png = cv2.imencode(".png", frames[0])[1].tobytes()
    s.sendall(pack(ESTIMATE, 14, png))  # the same connection still works
    msg_type, _, rid, body = read_message(s)
    assert msg_type == RESULT and rid == 14
    assert np.abs(np.array(body["hand"]["world_landmarks"]) - local[0].world_landmarks).max() < 1e-3
    s.close()


def test_token(token_server, frames, local):
    with pytest.raises(RemoteError, match="wrong token"):
        RemoteHands(token_server.server, token="guess")
    s = raw(token_server)  # no AUTH: refused and dropped
    s.sendall(pack(ESTIMATE, 1, encode_image(frames[0])))
    msg_type, flags, _, body = read_message(s)
    assert msg_type == ERROR and body["code"] == "unauthorized" and flags & FLAG_CLOSE
    s.close()
    s = raw(token_server)  # health needs no token
    s.sendall(pack(HEALTH, 2))
    assert read_message(s)[3]["auth"] is True
    s.sendall(pack(AUTH, 3, b"s3cret"))
    assert read_message(s)[3] == {"ok": True}
    s.close()
    good_client_works(token_server, frames, local, token="s3cret")


def test_too_many_clients_are_refused(token_server):
    held = [raw(token_server) for _ in range(3)]
    try:
        time.sleep(0.2)
        with pytest.raises(RemoteError, match="too many clients"):
            RemoteHands(token_server.server, token="s3cret")
    finally:
        for s in held:
            s.close()


def test_helpers_and_registry():
    assert parse_address("10.0.0.2:4000") == ("10.0.0.2", 4000)
    assert parse_address("[::1]:5") == ("::1", 5) and parse_address("host") == ("host", 3333)
    for bad in ("host:port", "host:0", ":80", ""):
        with pytest.raises(ConfigError):
            parse_address(bad)
    img = np.zeros((30, 50, 3), np.uint8)
    assert image_dimensions(encode_image(img, "jpeg")) == ("jpeg", 50, 30)
    assert image_dimensions(encode_image(img, "png")) == ("png", 50, 30)
    with pytest.raises(ValueError):
        image_dimensions(b"\xff\xd8\xff")
    with pytest.raises(RemoteError, match="cannot connect"):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        create_backend("remote", server=f"127.0.0.1:{port}")


def test_a_malformed_answer_fails_that_request_at_once_and_the_connection_goes_on():
    """A server answering {"hand": [1, 2]}, then a JSON list, then no hand: the first two
    requests fail at once (not at the client's timeout), the third gets its answer."""
    answers = [json.dumps({"hand": [1, 2]}).encode(), b"[1]", json.dumps({"hand": None}).encode()]
    listener = socket.create_server(("127.0.0.1", 0))

    def exactly(conn, n):
        data = b""
        while len(data) < n:
            chunk = conn.recv(n - len(data))
            if not chunk:
                raise ConnectionError("closed")
            data += chunk
        return data

    def serve():
        conn, _ = listener.accept()
        with conn:
            while True:
                try:
                    _, _, msg_type, _, request_id, length = HEADER.unpack(exactly(conn, HEADER.size))
                    exactly(conn, length)
                except (OSError, ConnectionError, struct.error):
                    return
                if msg_type == HEALTH:
                    conn.sendall(pack(HEALTH_REPLY, request_id, b"{}"))
                elif answers:
                    conn.sendall(pack(RESULT, request_id, answers.pop(0)))

    threading.Thread(target=serve, daemon=True).start()
    frame = np.zeros((32, 32, 3), np.uint8)
    client = RemoteHands(f"127.0.0.1:{listener.getsockname()[1]}", timeout=30.0)
    try:
        for _ in range(2):
            t0 = time.perf_counter()
            with pytest.raises(RemoteError, match="malformed"):
                client.estimate(frame)
            assert time.perf_counter() - t0 < 10.0  # at once, not after the 30 s timeout
        assert client.estimate(frame) is None
    finally:
        client.close()
        listener.close()
