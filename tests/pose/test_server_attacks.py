"""The pose server (smashg_torch.pose.server) against hostile clients, written from the wire format in
smashg_torch.pose.remote: cheap refusal of hostile images, deadlines for reading and writing, the
per-address cap with eviction of unauthenticated and idle connections, the global byte budget,
cancelled work of vanished clients, and one combined attack during which good clients are served."""
import json
import os
import socket
import struct
import threading
import time
import zlib

import cv2
import numpy as np
import pytest
from conftest import FIXTURES, read_message

from smashg_torch.errors import ConfigError
from smashg_torch.pose.remote import RemoteError, RemoteHands
from smashg_torch.pose.server import PoseServer, ServerThread, image_dimensions
from smashg_torch.pose.wire import AUTH, ERROR, ESTIMATE, FLAG_CLOSE, HEADER, HEALTH, HEALTH_REPLY, MAGIC, RESULT, pack

PHOTO_BYTES = (FIXTURES / "handSrc.jpg").read_bytes()
MB = 1024 * 1024


def raw(address, timeout=10.0) -> socket.socket:
    s = socket.create_connection(address, timeout=timeout)
    s.settimeout(timeout)
    return s


def closed_by_server(s) -> bool:
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return True
    except (ConnectionResetError, BrokenPipeError):
        return True
    except socket.timeout:
        return False


def png_bytes(width, height):
    return cv2.imencode(".png", np.full((height, width, 3), 100, np.uint8))[1].tobytes()


def png_bomb(side=20000) -> bytes:
    """A small PNG (1-bit gray, all black) that decodes to side x side pixels."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\0" * (1 + (side + 7) // 8)
    z = zlib.compressobj(9)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def marker_payload(n=8 * MB) -> bytes:
    """An 8 MB 'JPEG' of nothing but tiny comment segments (the old header walker's worst case)."""
    return (b"\xff\xd8" + b"\xff\xfe\x00\x02" * (n // 4))[:n]


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


@pytest.fixture(scope="module")
def server():
    with ServerThread(workers=2, threads=1, read_timeout=1.5, hello_timeout=1.5, write_timeout=1.5, evict_after=0.3,
                      max_in_flight=4, max_clients=16, max_per_ip=8) as srv:
        yield srv


def good_answer(srv, token=None):
    with RemoteHands(srv.server, token=token, timeout=30) as c:
        hand = c.submit_encoded(PHOTO_BYTES).result(30)
    assert hand is not None
    return hand


# --- (a) images -------------------------------------------------------------------------------------
def test_jpeg_header_walk_is_bounded():
    for payload in (marker_payload(), b"\xff\xd8" + b"\xff" * (8 * MB), b"\xff\xd8" + b"\xff\xd0" * (4 * MB)):
        t0 = time.perf_counter()
        with pytest.raises(ValueError, match="malformed JPEG"):
            image_dimensions(payload)
        assert time.perf_counter() - t0 < 0.5  # the old walk took seconds; on a busy machine a pass over 8 MB can take tens of ms
    assert image_dimensions(PHOTO_BYTES) == ("jpeg", 640, 480)
    # fill bytes before a frame header are still allowed
    assert image_dimensions(b"\xff\xd8\xff\xff\xff\xc0\x00\x11\x08\x00\x1e\x00\x32") == ("jpeg", 50, 30)


def test_degenerate_and_bomb_images_get_bad_image_without_a_traceback(server, caplog):
    bomb = png_bomb()
    assert len(bomb) < 200_000
    s = raw(server.address)
    cases = {1: png_bytes(1, 1), 2: png_bytes(5000, 1), 3: png_bytes(1, 5000),
             4: cv2.imencode(".jpg", np.zeros((1, 5000, 3), np.uint8))[1].tobytes(), 5: bomb, 6: marker_payload()}
    t0 = time.perf_counter()
    with caplog.at_level("INFO", logger="smashg_torch.serve"):
        for rid, payload in cases.items():
            s.sendall(pack(ESTIMATE, rid, payload))
        answers = {}
        for _ in cases:
            msg_type, flags, rid, body = read_message(s)
            assert msg_type == ERROR and not flags & FLAG_CLOSE, body
            answers[rid] = body
    assert time.perf_counter() - t0 < 5
    assert {r: a["code"] for r, a in answers.items()} == {r: "bad_image" for r in cases}
    assert "1x1" in answers[1]["error"] and "20000x20000" in answers[5]["error"]
    assert not [r for r in caplog.records
                if r.name == "smashg_torch.serve" and (r.exc_info or r.levelname in ("ERROR", "CRITICAL"))]
    s.sendall(pack(ESTIMATE, 9, PHOTO_BYTES))  # the connection still works
    assert read_message(s)[0] == RESULT
    s.close()


# --- (b) deadlines ----------------------------------------------------------------------------------
def test_a_client_that_never_reads_is_dropped(server):
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(server.address)
    s.settimeout(0.5)
    request = pack(HEALTH, 1) * 256
    t0 = time.monotonic()
    dropped = False
    while time.monotonic() - t0 < 20:
        try:
            s.sendall(request)
        except socket.timeout:
            continue
        except (BrokenPipeError, ConnectionResetError):
            dropped = True
            break
    s.close()
    assert dropped
    assert time.monotonic() - t0 < 12
    good_answer(server)


def test_the_first_request_has_a_short_deadline(server):
    s = raw(server.address)
    t0 = time.monotonic()
    msg_type, flags, _, body = read_message(s)
    assert msg_type == ERROR and body["code"] == "timeout" and "of connecting" in body["error"] and flags & FLAG_CLOSE
    assert 1.0 < time.monotonic() - t0 < 4
    s.close()


def test_one_deadline_for_header_and_payload(server):
    s = raw(server.address)
    s.sendall(pack(HEALTH, 1))  # a first request, so only the frame deadline applies
    read_message(s)
    frame = pack(ESTIMATE, 2, PHOTO_BYTES)
    t0 = time.monotonic()
    s.sendall(frame[:15])  # the header but one byte
    time.sleep(1.0)
    s.sendall(frame[15:16])  # the header is complete after 1 s; the payload follows slowly
    answer = None
    for k in range(16, 40):
        try:
            s.sendall(frame[k:k + 1])
        except (BrokenPipeError, ConnectionResetError):
            break
        s.settimeout(0.1)
        try:
            answer = read_message(s)
            break
        except socket.timeout:
            pass
    s.settimeout(10)
    if answer is None:
        answer = read_message(s)
    assert answer[0] == ERROR and answer[3]["code"] == "timeout"
    assert time.monotonic() - t0 < 2.5  # 1.5 s for the whole frame, not 1.5 s for each part
    s.close()


def test_a_client_idle_before_its_first_frame_is_kept(server):
    with RemoteHands(server.server, timeout=30) as c:  # it sends HEALTH on connecting
        time.sleep(2.0)  # longer than the hello timeout
        assert c.submit_encoded(PHOTO_BYTES).result(30) is not None


def test_new_limits_are_checked():
    for kwargs in ({"hello_timeout": 0}, {"write_timeout": -1}, {"evict_after": 0}, {"max_per_ip": 0},
                   {"max_queued_bytes": 1024, "max_bytes": 2048}):
        with pytest.raises(ConfigError):
            PoseServer(**kwargs)


# --- (c) connection caps ----------------------------------------------------------------------------
def test_idle_connections_do_not_lock_out_a_good_client(server):
    held = []
    try:
        for _ in range(200):
            try:
                held.append(raw(server.address, timeout=2))
            except OSError:
                pass
        time.sleep(0.4)  # older than evict_after
        t0 = time.monotonic()
        good_answer(server)
        assert time.monotonic() - t0 < 5
        health = server.pose_server.health()
        assert health["evicted"] >= 1 and health["refused"] >= 1 and health["clients"] <= 8
        # the oldest idle socket was the one dropped, and it was told why before the close
        msg_type, _, flags, body = read_message(held[0])
        assert msg_type == ERROR and body["code"] == "evicted" and "without a valid request" in body["error"]
    finally:
        for s in held:
            s.close()


def test_health_does_not_keep_an_unauthenticated_connection():
    with ServerThread(workers=1, threads=1, token="t0k", hello_timeout=1.0, read_timeout=1.0) as srv:
        s = raw(srv.address)
        t0 = time.monotonic()
        answer = None
        while time.monotonic() - t0 < 5:
            try:
                s.sendall(pack(HEALTH, 1))
                answer = read_message(s)
            except (BrokenPipeError, ConnectionResetError):
                break
            if answer is None or answer[0] != HEALTH_REPLY:
                break
            time.sleep(0.2)
        assert answer is not None and answer[0] == ERROR and answer[3]["code"] == "timeout"
        assert time.monotonic() - t0 < 3
        s.close()
        good_answer(srv, token="t0k")


# --- (d) budget and cancellation ---------------------------------------------------------------------
def test_the_global_byte_budget_answers_busy():
    with ServerThread(workers=1, threads=1, max_bytes=2 * MB, max_queued_bytes=4 * MB, max_in_flight=16) as srv:
        noise = np.random.default_rng(0).integers(0, 256, (1000, 1000, 3), np.uint8)
        big = cv2.imencode(".jpg", noise, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()  # ~1.5 MB, really decoded
        assert MB < len(big) < 2 * MB
        sockets = [raw(srv.address) for _ in range(3)]
        for s in sockets:
            s.sendall(b"".join(pack(ESTIMATE, i, big) for i in range(1, 9)))
        codes = []
        for s in sockets:
            for _ in range(8):
                msg_type, _, _, body = read_message(s)
                codes.append("result" if msg_type == RESULT else body["code"])
            s.close()
        assert "busy" in codes and "result" in codes
        assert srv.pose_server.stats["peak_queued_bytes"] <= 4 * MB
        deadline = time.monotonic() + 5
        while srv.pose_server.health()["queued_bytes"] and time.monotonic() < deadline:
            time.sleep(0.05)  # the last answers are sent just before their bytes are released
        assert srv.pose_server.health()["queued_bytes"] == 0
        good_answer(srv)


def test_queued_work_of_a_vanished_client_is_cancelled():
    with ServerThread(workers=1, threads=1, max_in_flight=4) as srv:
        good_answer(srv)  # warm up
        before = srv.pose_server.stats["served"]
        s = raw(srv.address)
        s.sendall(b"".join(pack(ESTIMATE, i, PHOTO_BYTES) for i in range(1, 41)))
        s.close()
        time.sleep(3)
        assert srv.pose_server.stats["served"] - before <= 8
        assert srv.pose_server.health()["in_flight"] == 0


# --- (e) everything at once --------------------------------------------------------------------------
def test_good_clients_are_served_under_attack():
    token = "good-token"
    stop = threading.Event()
    bomb, markers = png_bomb(), marker_payload()
    garbage = b"GET / HTTP/1.1\r\n\r\n" + os.urandom(256)

    def loop(attack):
        def run():
            while not stop.is_set():
                try:
                    attack()
                except OSError:
                    time.sleep(0.05)
        return threading.Thread(target=run, daemon=True)

    with ServerThread(workers=2, threads=1, token=token, read_timeout=2, hello_timeout=2, write_timeout=2,
                      evict_after=0.5) as srv:
        addr = srv.address
        reference = good_answer(srv, token)
        rss0 = rss_mb()

        def attack_garbage():
            with raw(addr, 2) as s:
                s.sendall(garbage)
                closed_by_server(s)

        def attack_4gb_header():
            with raw(addr, 2) as s:
                s.sendall(struct.pack(">4sBBHII", MAGIC, 1, ESTIMATE, 0, 1, 2 ** 32 - 1))
                closed_by_server(s)

        def attack_half_frame():
            with raw(addr, 5) as s:
                s.sendall(pack(AUTH, 1, token.encode()))  # even authenticated
                s.sendall(pack(ESTIMATE, 2, PHOTO_BYTES)[:5000])
                closed_by_server(s)

        def attack_slow_sender():
            with raw(addr, 5) as s:
                frame = pack(ESTIMATE, 1, PHOTO_BYTES)
                for k in range(0, len(frame), 64):
                    if stop.is_set():
                        break
                    s.sendall(frame[k:k + 64])
                    time.sleep(0.1)

        def attack_bomb():
            with raw(addr, 5) as s:
                s.sendall(pack(AUTH, 1, token.encode()) + pack(ESTIMATE, 2, bomb))
                read_message(s), read_message(s)

        def attack_no_read():
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.settimeout(1)
            s.connect(addr)
            with s:
                s.sendall(pack(AUTH, 1, token.encode()))
                for i in range(16):
                    s.sendall(pack(ESTIMATE, i + 2, PHOTO_BYTES))
                while not stop.is_set():
                    s.sendall(pack(HEALTH, 99) * 64)

        def attack_markers():
            with raw(addr, 10) as s:
                s.sendall(pack(AUTH, 1, token.encode()))
                for i in range(8):
                    s.sendall(pack(ESTIMATE, i + 2, markers))
                time.sleep(0.5)

        idle = []

        def attack_idle():
            while len(idle) < 200 and not stop.is_set():
                try:
                    idle.append(raw(addr, 1))
                except OSError:
                    pass
            time.sleep(0.5)
            for s in idle:
                s.close()
            idle.clear()

        attackers = [loop(a) for a in (attack_garbage, attack_4gb_header, attack_half_frame, attack_slow_sender, attack_bomb,
                                       attack_no_read, attack_markers, attack_markers, attack_idle)]
        peak = [rss0]

        def watch():
            while not stop.is_set():
                peak[0] = max(peak[0], rss_mb())
                time.sleep(0.05)

        watcher = threading.Thread(target=watch, daemon=True)
        for t in attackers + [watcher]:
            t.start()
        time.sleep(2)  # the attack is under way

        results, errors, latencies = {}, [], []

        def good(k):
            # A good client streams as a camera does: the next frame is sent before the last answer
            # is read, so it is never idle on the server (an idle one may be evicted when the server
            # is full: that rule is what frees room from the idle attackers).
            try:
                give_up = time.monotonic() + 10
                while True:  # a refused connection (busy) is retried, like a real client would
                    try:
                        c = RemoteHands(srv.server, token=token, timeout=15, max_in_flight=2)
                        break
                    except RemoteError as exc:
                        if ("busy" not in str(exc) and "too many" not in str(exc)) or time.monotonic() > give_up:
                            raise
                        time.sleep(0.1)
                with c:
                    got, sent = [], []
                    for i in range(6):
                        if i < 5:
                            sent.append((time.monotonic(), c.submit_encoded(PHOTO_BYTES)))
                        if i > 0:
                            t0, future = sent[i - 1]
                            got.append(future.result(15))
                            latencies.append(time.monotonic() - t0)
                results[k] = got
            except BaseException as exc:
                errors.append(exc)

        t0 = time.monotonic()
        goods = [threading.Thread(target=good, args=(k,)) for k in range(8)]
        for t in goods:
            t.start()
        for t in goods:
            t.join(25)
        elapsed = time.monotonic() - t0
        stop.set()
        for t in attackers + [watcher]:
            t.join(10)
        assert not errors, errors[0]
        assert sorted(results) == list(range(8))
        for got in results.values():
            for hand in got:
                assert hand is not None
                assert np.abs(hand.image_landmarks - reference.image_landmarks).max() < 1e-6
        assert elapsed < 20 and max(latencies) < 10, (elapsed, max(latencies))
        growth = peak[0] - rss0
        print(f"under attack: 8 clients x 5 frames in {elapsed:.2f} s, latency max {max(latencies):.2f} s, "
              f"RSS growth {growth:.0f} MB, stats {srv.pose_server.stats}")
        assert growth < 200, growth


# --- (f) the log under a flood ----------------------------------------------------------------------
def test_log_rate_limit_counts_and_summarises_repeats():
    import logging

    from smashg_torch.pose.server import LogRateLimit

    now = [0.0]
    limit = LogRateLimit(burst=3, window=10.0, clock=lambda: now[0])

    def record(msg, level=logging.WARNING):
        return logging.LogRecord("x", level, __file__, 1, msg, ("peer",), None)

    passed = [limit.filter(record("%s: bad header; disconnecting")) for _ in range(50)]
    assert passed == [True] * 3 + [False] * 47
    assert limit.filter(record("%s: connected", logging.INFO))  # another template is not held back
    now[0] = 10.5
    r = record("%s: bad header; disconnecting")
    assert limit.filter(r) and "47 more like this" in r.getMessage()
    r = record("%s: bad header; disconnecting")
    assert limit.filter(r) and "more like this" not in r.getMessage()


def test_a_flood_of_garbage_clients_logs_a_bounded_number_of_lines(server, caplog):
    with caplog.at_level("INFO", logger="smashg_torch.serve"):
        for _ in range(60):
            s = raw(server.address)
            s.sendall(b"GET / HTTP/1.1\r\n\r\n" + b"x" * 64)
            assert closed_by_server(s)
            s.close()
        time.sleep(0.2)
    lines = [r for r in caplog.records if r.name == "smashg_torch.serve"]
    per_template = {}
    for r in lines:
        per_template[r.msg] = per_template.get(r.msg, 0) + 1
    assert per_template and max(per_template.values()) <= 20, per_template
    assert len(lines) < 60 * 2  # without the limit: connected + refused + closed for each of the 60


# --- (e) address groups, unknown messages, token guessing ------------------------------------------
def test_address_groups():
    from smashg_torch.pose.server import address_group

    assert address_group("127.0.0.1") == address_group("127.0.0.2") == address_group("127.1.2.3") == address_group("::1")
    assert address_group("2001:db8::1") == address_group("2001:db8::ffff:2") == "2001:db8::/64"
    assert address_group("2001:db8:0:1::1") != address_group("2001:db8::1")
    assert address_group("::ffff:10.0.0.1") == address_group("10.0.0.1") == "10.0.0.1"
    assert address_group("10.0.0.1") != address_group("10.0.0.2") and address_group("not an ip") == "not an ip"


def test_unknown_messages_from_other_loopback_addresses_do_not_lock_a_client_out():
    """Sockets on 127.0.0.1 and 127.0.0.2 sending an unknown message type every 0.2 s: they count
    as one address (the cap), prove nothing and keep no slot, so a client from 127.0.0.3 gets in."""
    with ServerThread(workers=1, threads=1, max_clients=64, max_per_ip=4, evict_after=0.5, read_timeout=2.0) as srv:
        held = []
        for k in range(4):
            s = socket.socket()
            s.settimeout(5)
            s.bind((f"127.0.0.{1 + k % 2}", 0))
            s.connect(srv.address)
            held.append(s)
        stop = threading.Event()

        def chatter():
            while not stop.is_set():
                for s in held:
                    try:
                        s.sendall(pack(99, 7))
                    except OSError:
                        pass
                time.sleep(0.2)

        t = threading.Thread(target=chatter, daemon=True)
        t.start()
        try:
            time.sleep(0.8)  # older than evict_after, and chattering
            good = socket.socket()
            good.settimeout(5)
            good.bind(("127.0.0.3", 0))
            good.connect(srv.address)
            good.sendall(pack(HEALTH, 1))
            answer = read_message(good)
            assert answer is not None and answer[0] == HEALTH_REPLY, answer
            good.close()
            assert srv.pose_server.health()["evicted"] >= 1
        finally:
            stop.set()
            t.join(2)
            for s in held:
                s.close()


def test_wrong_tokens_are_slowed_more_with_every_failure(monkeypatch):
    from smashg_torch.pose import server as server_module

    monkeypatch.setattr(server_module, "WRONG_TOKEN_DELAY", 0.1)
    with ServerThread(workers=1, threads=1, token="right", read_timeout=5.0) as srv:
        took = []
        for _ in range(4):
            s = raw(srv.address)
            t0 = time.monotonic()
            s.sendall(pack(AUTH, 1, b"guess"))
            msg_type, flags, _, body = read_message(s)
            took.append(time.monotonic() - t0)
            assert msg_type == ERROR and body["code"] == "unauthorized" and flags & FLAG_CLOSE
            s.close()
        # 0.1, 0.2, 0.4, 0.8 s: doubling with each failure from the same addresses
        assert took[0] >= 0.09 and took[3] >= 0.75 and took[3] > 3 * took[0], took
        good_answer(srv, token="right")


def test_the_token_comes_from_a_file_or_the_environment(tmp_path, monkeypatch):
    from smashg_torch.pose.wire import TOKEN_ENV, resolve_token

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert resolve_token() is None
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    assert resolve_token() == "from-env"
    (tmp_path / "tok").write_text("from-file\n")
    assert resolve_token(token_file=tmp_path / "tok") == "from-file"
    assert resolve_token("given") == "given"
    (tmp_path / "empty").write_text("\n")
    for bad, message in ((tmp_path / "empty", "empty"), (tmp_path / "none", "cannot be read")):
        with pytest.raises(ConfigError, match=message):
            resolve_token(token_file=bad)
    with pytest.raises(ConfigError, match="not both"):
        resolve_token("a", tmp_path / "tok")


def test_jpeg_walk_reads_markers_as_libjpeg_does():
    """FF 00 is no segment for libjpeg: a walk that took its next two bytes as a length would
    jump into the real frame header and read a decoy 16x16 there, while libjpeg decodes
    16384x16384. Refused instead."""
    real_sof = b"\xff\xc0\x00\x11\x08\x40\x00\x40\x00\x03" + b"\x01\x11\x00\xff\xc0\x00\x11\x08\x00\x10\x00\x10"
    payload = b"\xff\xd8" + b"\xff\x00\x00\x0f" + real_sof + b"\x00" * 16
    assert payload[2 + 2 + 0x0f:2 + 2 + 0x0f + 2] == b"\xff\xc0"  # where a walk that trusted FF 00 lands: the decoy
    with pytest.raises(ValueError, match="FF 00"):
        image_dimensions(payload)


def test_a_jpeg_repeating_its_last_scan_is_refused_before_decoding():
    img = cv2.imdecode(np.frombuffer(PHOTO_BYTES, np.uint8), cv2.IMREAD_COLOR)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    progressive = buf.tobytes()
    assert 2 <= progressive.count(b"\xff\xda") <= 16
    assert image_dimensions(progressive) == ("jpeg", 640, 480)  # a real progressive photo is fine
    last = progressive.rindex(b"\xff\xda")
    repeated = progressive[:last] + progressive[last:-2] * 200 + b"\xff\xd9"
    assert cv2.imdecode(np.frombuffer(repeated, np.uint8), cv2.IMREAD_COLOR) is not None  # libjpeg would decode it, slowly
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="scans"):
        image_dimensions(repeated)
    assert time.perf_counter() - t0 < 0.5


def _noise_jpeg():
    noise = np.random.default_rng(0).integers(0, 256, (1000, 1000, 3), np.uint8)
    big = cv2.imencode(".jpg", noise, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()  # ~1.5 MB, really decoded
    assert MB < len(big) < 2 * MB
    return big


def _answers(s, n):
    codes = []
    for _ in range(n):
        msg_type, _, _, body = read_message(s)
        codes.append("result" if msg_type == RESULT else body["code"])
    return codes


def test_the_per_connection_share_alone_answers_busy():
    """One connection pipelining five 1.5 MB frames (7.5 MB) under a global budget of 8 MB that it
    never reaches: only its own share (a quarter, 2 MB) makes the later frames busy."""
    with ServerThread(workers=1, threads=1, max_bytes=2 * MB, max_queued_bytes=8 * MB, max_in_flight=16) as srv:
        assert srv.pose_server.max_queued_per_connection == 2 * MB
        big = _noise_jpeg()
        s = raw(srv.address)
        s.sendall(b"".join(pack(ESTIMATE, i, big) for i in range(1, 6)))
        codes = _answers(s, 5)
        s.close()
        assert "busy" in codes and "result" in codes, codes
        assert srv.pose_server.stats["peak_queued_bytes"] <= 2 * MB


def test_the_global_budget_alone_answers_busy():
    """Six connections with one 1.5 MB frame each (one message is always within a connection's
    share): only the global budget of 4 MB makes some of them busy."""
    with ServerThread(workers=1, threads=1, max_bytes=2 * MB, max_queued_bytes=4 * MB, max_in_flight=16) as srv:
        big = _noise_jpeg()
        sockets = [raw(srv.address) for _ in range(6)]
        for s in sockets:
            s.sendall(pack(ESTIMATE, 1, big))
        codes = [c for s in sockets for c in _answers(s, 1)]
        for s in sockets:
            s.close()
        assert "busy" in codes and "result" in codes, codes
        assert srv.pose_server.stats["peak_queued_bytes"] <= 4 * MB


def slow_progressive_jpeg() -> bytes:
    """A 1.9 MB progressive JPEG of 4096x4096 pixels within every header limit (63 scans: its
    last repeated) that libjpeg takes seconds to decode (2 s here; one pass per scan)."""
    img = np.full((4096, 4096, 3), 128, np.uint8)
    img[::64] = 30
    progressive = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    last = progressive.rindex(b"\xff\xda")
    data = progressive[:last] + progressive[last:-2] * 54 + b"\xff\xd9"
    assert image_dimensions(data) == ("jpeg", 4096, 4096) and data.count(b"\xff\xda") == 63
    return data


def test_a_slow_decode_is_stopped_at_its_deadline_and_blocks_no_worker():
    """Two slow JPEGs (one per worker, as in the attack that made a good photo wait 21 s): each
    is answered bad_image at --decode-timeout, and a good photo sent meanwhile is served at once."""
    slow = slow_progressive_jpeg()
    with ServerThread(workers=2, threads=1, decode_timeout=0.3, max_bytes=4 * MB) as srv:
        good_answer(srv)
        srv.pose_server._isolated.decode(PHOTO_BYTES, 30)  # start the child process (the first decode starts it)
        attackers = [raw(srv.address, timeout=30) for _ in range(2)]
        t0 = time.monotonic()
        for i, s in enumerate(attackers):
            s.sendall(pack(ESTIMATE, i + 1, slow))
        time.sleep(0.1)
        good_t0 = time.monotonic()
        good_answer(srv)
        good_s = time.monotonic() - good_t0
        codes = []
        for s in attackers:
            msg_type, _, _, body = read_message(s)
            codes.append((msg_type, body.get("code"), body.get("error", "")))
            s.close()
        both_s = time.monotonic() - t0
        assert all(t == ERROR and code == "bad_image" and "decode-timeout" in text for t, code, text in codes), codes
        assert srv.pose_server.health()["decodes_stopped"] == 2
    assert good_s < 1.5, f"a good photo waited {good_s:.2f} s behind two slow decodes"
    assert both_s < 1.8, f"two slow decodes took {both_s:.2f} s to be stopped at 0.3 s each"


def test_the_decode_of_a_client_that_has_gone_is_stopped():
    """With a generous deadline, a slow decode would run to its end (2 s); its client leaving
    stops it at once."""
    slow = slow_progressive_jpeg()
    with ServerThread(workers=1, threads=1, decode_timeout=60, max_bytes=4 * MB) as srv:
        server = srv.pose_server
        server._isolated.decode(PHOTO_BYTES, 30)
        s = raw(srv.address)
        s.sendall(pack(ESTIMATE, 1, slow))
        time.sleep(0.3)
        s.close()
        deadline = time.monotonic() + 1.0
        while server.health()["decodes_stopped"] == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.health()["decodes_stopped"] == 1
        assert server.stats["served"] == 0
        good_answer(srv)  # and the next frame is decoded by a fresh child
