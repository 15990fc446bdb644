#!/usr/bin/env python
"""What the hostile inputs of the hardening rounds cost now: one row per attack, with the answer
it gets, the wall time to that answer and the growth of this process's peak memory.

    python experiments/bench_attacks.py
    python experiments/bench_attacks.py --only mano,jpeg

Each input is made here, the same way as the attack it stands for (sizes in the table). The
pose-server rows run a real server (``ServerThread``, 2 workers) in this process: two slow
progressive JPEGs sent at once, one per worker, with a good photo sent just after them
("good photo" is its latency), and a client that sends a slow JPEG and goes away (the time
until its decode is stopped). Peak memory is the rise of this process's VmHWM (reset before
each row through /proc/self/clear_refs), so it covers every thread; figures depend on the
machine and on what else runs on it.
"""
from __future__ import annotations

import argparse
import io
import json
import socket
import struct
import sys
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PHOTO = ROOT / "tests" / "fixtures" / "handSrc.jpg"
MB = 2**20


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def measure(fn):
    """(what fn returns, seconds, peak memory growth in MB)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current RSS
    except OSError:
        pass
    base = _status_kb("VmRSS")
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    return out, dt, max(0, _status_kb("VmHWM") - base) / 1024


def refused(fn, *errors):
    try:
        fn()
    except errors as exc:
        return f"refused: {str(exc).split(': ', 1)[-1][:70]}"
    return "ACCEPTED"


# --- files from others -------------------------------------------------------------------------
def npz_bomb(tmp: Path) -> Path:
    from numpy.lib import format as npy

    path = tmp / "bomb.npz"
    n = 2100 * MB // 8
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("keypoints.npy", "w", force_zip64=True) as f:
            npy.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (n // 63, 21, 3)})
            chunk = bytes(MB)
            for _ in range(2100):
                f.write(chunk)
    return path


def rows_files(tmp: Path):
    from smashg_torch.data.dataset import load_clip, load_dataset
    from smashg_torch.errors import SmashgError

    bomb = npz_bomb(tmp)
    yield ("npz zip bomb (clip)", f"{bomb.stat().st_size / MB:.1f} MB -> 2.1 GB", "2.1 GB inflated",
           *measure(lambda: refused(lambda: load_clip(bomb), SmashgError)))
    deep = tmp / "deep"
    deep.mkdir()
    (deep / "dataset.json").write_text("[" * 200_000)
    yield ("deep JSON dataset.json", "200,000 '['", "RecursionError",
           *measure(lambda: refused(lambda: load_dataset(deep), SmashgError)))


def rows_mano(tmp: Path):
    from smashg_torch.hand_model import HandModelError, mano

    memo = tmp / "memo" / "MANO_LEFT.pkl"
    memo.parent.mkdir()
    memo.write_bytes(b"\x80\x02N" + b"r" + struct.pack("<I", 2**31) + b".")
    yield ("MANO pkl: huge memo index", "9 bytes", "GBs allocated",
           *measure(lambda: refused(lambda: mano.read_mano_pkl(memo), HandModelError)))
    keys = b"".join(b"\x8a\x10" + (k * (2**61 - 1)).to_bytes(16, "little") + b"K\x00" for k in range(1, 40_001))
    coll = tmp / "coll" / "MANO_LEFT.pkl"
    coll.parent.mkdir()
    coll.write_bytes(b"\x80\x02}(" + keys + b"u.")
    yield ("MANO pkl: colliding dict keys", f"40,000 keys, {coll.stat().st_size // 1024} kB", "38 s",
           *measure(lambda: refused(lambda: mano.read_mano_pkl(coll), HandModelError)))
    build = tmp / "build" / "MANO_LEFT.pkl"
    build.parent.mkdir()
    build.write_bytes(b"\x80\x02cnumpy.core.multiarray\nscalar\nN}X\x05\x00\x00\x00valueNs\x86b.")

    def build_attack():
        refused(lambda: mano.read_mano_pkl(build), HandModelError)
        return "no effect on later loads" if callable(mano._ScalarStub.value) else "STAND-IN CHANGED"

    yield ("MANO pkl: BUILD on an allowed global", f"{build.stat().st_size} bytes", "stand-ins changed for the process",
           *measure(build_attack))


def png_bomb(side=20000) -> bytes:
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\0" * (1 + (side + 7) // 8)
    z = zlib.compressobj(9)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0))
            + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def rows_images(tmp: Path):
    from smashg_torch.errors import SmashgError
    from smashg_torch.pose.extract import check_image_size
    from smashg_torch.pose.server import image_dimensions

    png = tmp / "bomb.png"
    png.write_bytes(png_bomb())
    yield ("extract: 1-bit PNG of 20000x20000", f"{png.stat().st_size // 1024} kB", "2.5 GB",
           *measure(lambda: refused(lambda: check_image_size(png), SmashgError)))
    real_sof = b"\xff\xc0\x00\x11\x08\x40\x00\x40\x00\x03" + b"\x01\x11\x00\xff\xc0\x00\x11\x08\x00\x10\x00\x10"
    decoy = b"\xff\xd8" + b"\xff\x00\x00\x0f" + real_sof + b"\x00" * 16
    yield ("server: JPEG with FF 00 and a decoy header", f"{len(decoy)} bytes", "1.6 GB before bad_image",
           *measure(lambda: refused(lambda: image_dimensions(decoy), ValueError)))
    prog = cv2.imencode(".jpg", np.full((4096, 4096, 3), 128, np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    last = prog.rindex(b"\xff\xda")
    repeated = prog[:last] + prog[last:-2] * 1000 + b"\xff\xd9"
    yield ("server: progressive JPEG, last scan x1000", f"{len(repeated) // 1024} kB", "40 s",
           *measure(lambda: refused(lambda: image_dimensions(repeated), ValueError)))


def slow_jpeg() -> bytes:
    img = np.full((4096, 4096, 3), 128, np.uint8)
    img[::64] = 30
    prog = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    last = prog.rindex(b"\xff\xda")
    return prog[:last] + prog[last:-2] * 54 + b"\xff\xd9"


def rows_server(tmp: Path):
    from smashg_torch.pose.remote import RemoteHands
    from smashg_torch.pose.server import ServerThread
    from smashg_torch.pose.wire import ESTIMATE, HEADER_SIZE, pack, unpack_header

    slow = slow_jpeg()
    photo = PHOTO.read_bytes()
    t0 = time.perf_counter()
    plain = cv2.imdecode(np.frombuffer(slow, np.uint8), cv2.IMREAD_COLOR) is not None
    decode_s = time.perf_counter() - t0

    def read_answer(s):
        head = b""
        while len(head) < HEADER_SIZE:
            head += s.recv(HEADER_SIZE - len(head))
        *_, length = unpack_header(head)
        body = b""
        while len(body) < length:
            body += s.recv(length - len(body))
        return json.loads(body)

    with ServerThread(workers=2, threads=1, max_bytes=4 * MB) as srv:
        with RemoteHands(srv.server, timeout=60) as c:
            c.submit_encoded(photo).result(60)
        srv.pose_server._isolated.decode(photo, 30)  # the child process is started once, on first use

        def two_slow_and_a_good_photo():
            attackers = [socket.create_connection(srv.address, timeout=60) for _ in range(2)]
            for i, s in enumerate(attackers):
                s.sendall(pack(ESTIMATE, i + 1, slow))
            time.sleep(0.1)
            g0 = time.perf_counter()
            with RemoteHands(srv.server, timeout=60) as c:
                c.submit_encoded(photo).result(60)
            good = time.perf_counter() - g0
            codes = [read_answer(s).get("code") or "result" for s in attackers]
            both = time.perf_counter() - g0
            for s in attackers:
                s.close()
            return f"{'/'.join(codes)} after {both:.1f} s, off the workers; good photo {good * 1000:.0f} ms"

        yield ("server: 2 slow progressive JPEGs (one per worker)",
               f"{len(slow) // 1024} kB, 4096x4096, 63 scans ({decode_s:.1f} s to decode{'' if plain else ', undecodable'})",
               "good photo 21 s", *measure(two_slow_and_a_good_photo))

        def vanished():
            before = srv.pose_server.health()["decodes_stopped"]
            s = socket.create_connection(srv.address, timeout=60)
            s.sendall(pack(ESTIMATE, 1, slow))
            time.sleep(0.3)
            s.close()
            gone = time.perf_counter()
            while srv.pose_server.health()["decodes_stopped"] == before and time.perf_counter() - gone < 30:
                time.sleep(0.005)
            return f"decode stopped {(time.perf_counter() - gone) * 1000:.0f} ms after the client left"

        yield ("server: slow JPEG, client leaves", f"{len(slow) // 1024} kB", "decode ran to its end", *measure(vanished))


def rows_viewer(tmp: Path):
    from smashg_torch.data.dataset import Clip, Dataset, save_dataset
    from smashg_torch.viewer import build_catalog

    base = np.random.default_rng(0).normal(size=(1, 21, 3)) * 0.05
    save_dataset(Dataset([Clip("long", "ok", np.ones(12_000, bool), keypoints=np.repeat(base, 12_000, 0))], ["ok"]),
                 tmp / "viewer" / "d")

    def listing():
        cat = build_catalog([tmp / "viewer"])
        return f"not listed ({len(cat.warnings)} warning)" if not cat.entries else "LISTED"

    yield ("viewer: a clip of 12,000 frames", "12,000 frames", "76 s, 1.2 GB, 154 MB cache", *measure(listing))


GROUPS = {"files": rows_files, "mano": rows_mano, "jpeg": rows_images, "server": rows_server, "viewer": rows_viewer}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default=",".join(GROUPS), help=f"groups of rows, comma-separated (default: all: {','.join(GROUPS)})")
    args = p.parse_args(argv)
    groups = [g.strip() for g in args.only.split(",") if g.strip()]
    unknown = [g for g in groups if g not in GROUPS]
    if unknown:
        p.error(f"unknown group(s) {', '.join(unknown)}; choose from {', '.join(GROUPS)}")
    print("| attack | input | before (issue 17) | answer now | time | peak memory |")
    print("|---|---|---|---|---:|---:|")
    with tempfile.TemporaryDirectory() as d:
        for g in groups:
            for name, size, before, answer, seconds, mb in GROUPS[g](Path(d)):
                print(f"| {name} | {size} | {before} | {answer} | {seconds * 1000:.0f} ms | {mb:.0f} MB |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
