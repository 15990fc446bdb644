"""The viewer's server without a browser: what it lists, the binary mesh payload and its cache,
and that no request reaches a file outside the served folders."""
import http.client
import json
import os
import re
import shutil

import numpy as np
import pytest
from conftest import ROOT

from smashg_torch.viewer import Meshes, ViewerThread, build_catalog, decode_mesh, frame_bytes
from smashg_torch.viewer.payload import FACES_HEADER, MESH_HEADER


def get(srv, path, method="GET"):
    host, port = srv.server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=120)
    conn.putrequest(method, path, skip_accept_encoding=True)  # the path goes out exactly as written
    conn.endheaders()
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, dict(r.getheaders()), body


@pytest.fixture(scope="module")
def served(viewer_folder, tmp_path_factory):
    folder = tmp_path_factory.mktemp("served_copy") / "served"
    shutil.copytree(viewer_folder, folder)  # this module writes mesh caches into it
    cat = build_catalog([folder])
    with ViewerThread(cat, port=0) as srv:
        yield folder, cat, srv


def test_the_catalog_lists_real_and_synthesised_clips_and_finds_the_model(served):
    folder, cat, srv = served
    kinds = {(e.label, e.kind) for e in cat.entries}
    assert ("ok", "real") in kinds and ("ok", "synthesised") in kinds and ("paper", "real") in kinds
    assert sum(e.kind == "synthesised" for e in cat.entries) == 2
    assert [d.name for d in cat.models["ok"]] == ["krr"] and "paper" not in cat.models
    status, headers, body = get(srv, "/api/clips")
    clips = json.loads(body)
    assert status == 200 and len(clips) == len(cat.entries) and {c["kind"] for c in clips} == {"real", "synthesised"}
    assert all(set(c) >= {"id", "name", "label", "frames", "fps"} for c in clips)


def test_the_mesh_is_binary_and_its_size_per_frame_is_what_the_vertex_count_implies(served):
    folder, cat, srv = served
    status, headers, faces = get(srv, "/api/faces")
    assert status == 200 and headers["Content-Type"] == "application/octet-stream"
    magic, _, F, V = FACES_HEADER.unpack_from(faces)
    assert magic == b"SMGF" and len(faces) == FACES_HEADER.size + 12 * F and V > 500
    entry = next(e for e in cat.entries if e.kind == "synthesised")
    status, headers, body = get(srv, f"/api/clips/{entry.index}/mesh")
    T = len(entry.clip)
    assert status == 200 and headers["Content-Type"] == "application/octet-stream"
    assert len(body) == int(headers["Content-Length"]) == MESH_HEADER.size + T * frame_bytes(V) + (-T % 4)
    mesh = decode_mesh(body)
    assert (mesh["T"], mesh["V"], mesh["K"]) == (T, V, 21) and np.isfinite(mesh["vertices"]).all()
    # the mesh follows the clip: its fitted wrist region sits on the clip's wrist, frame by frame
    centre = mesh["vertices"].mean(axis=1)
    assert np.linalg.norm(centre - entry.clip.keypoints.mean(axis=1), axis=1).max() < 0.05
    assert np.allclose(mesh["keypoints"], entry.clip.keypoints, atol=1e-6)
    faces_arr = np.frombuffer(faces, "<u4", offset=FACES_HEADER.size).reshape(F, 3)
    assert faces_arr.max() == V - 1


def test_the_ik_runs_once_per_clip_and_is_cached_beside_it(served, monkeypatch):
    folder, cat, srv = served
    entry = next(e for e in cat.entries if e.kind == "real" and e.label == "paper")
    first = Meshes().mesh(entry)
    cache = Meshes.cache_path(entry)
    assert cache.is_file() and cache.parent == entry.path.parent and cache.name.startswith(".")

    def no_ik(*a, **k):
        raise AssertionError("the IK ran again")

    monkeypatch.setattr("smashg_torch.hand_model.ik.fit_keypoints", no_ik)
    assert Meshes().mesh(entry) == first  # a new server process reads the cache
    st = os.stat(entry.path)
    os.utime(entry.path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the clip changed: the cache is stale
    with pytest.raises(AssertionError, match="the IK ran again"):
        Meshes().mesh(entry)


def test_the_plane_has_the_field_and_the_clip_path(served):
    folder, cat, srv = served
    ok = next(e for e in cat.entries if e.label == "ok" and e.kind == "synthesised")
    plane = json.loads(get(srv, f"/api/clips/{ok.index}/plane")[2])
    assert plane["model"] == "ok/krr" and len(plane["grid"]) == len(plane["arrows"]) == 15 * 15
    assert len(plane["trajectory"]) == len(ok.clip) and all(p is not None for p in plane["trajectory"])
    step = np.abs(np.asarray(plane["arrows"])).sum(axis=1)
    assert step.max() > 0  # the field moves somewhere
    paper = next(e for e in cat.entries if e.label == "paper")
    assert json.loads(get(srv, f"/api/clips/{paper.index}/plane")[2])["model"] is None


@pytest.mark.parametrize("path", [
    "/static/../pyproject.toml", "/static/%2e%2e/%2e%2e/pyproject.toml", "/%2e%2e/%2e%2e/etc/passwd",
    "/static/..%2f..%2fpyproject.toml", "/static/vendor/../../__init__.py", "/api/clips/../../../etc/passwd",
    "//etc/passwd", "/etc/passwd", "/real/dataset.json", "/api/clips/0/mesh/../../../../etc/passwd",
    "/api/clips/-1/mesh", "/api/clips/99999/mesh", "/api/clips/0/other", "/static/viewer.js%00.png",
    "/static/%5c..%5cpyproject.toml", "/static/index.html", "/api/clips/0x1/mesh",
])
def test_unknown_and_escaping_paths_are_404(served, path):
    status, headers, body = get(served[2], path)
    assert status == 404 and body == b"not found\n"


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH", "OPTIONS"])
def test_only_get(served, method):
    status, headers, _ = get(served[2], "/api/clips", method)
    assert status == 405 and headers["Allow"] == "GET, HEAD"


def test_the_page_loads_nothing_from_elsewhere(served):
    status, headers, html = get(served[2], "/")
    assert status == 200 and "default-src 'self'" in headers["Content-Security-Policy"]
    for path in ("/", "/static/viewer.js", "/static/viewer.css"):
        text = get(served[2], path)[2].decode()
        assert not re.search(r"https?://", text), path
    bundle = get(served[2], "/static/vendor/three.bundle.min.js")[2][:200].decode()
    pinned = json.loads((ROOT / "tools" / "viewer" / "package.json").read_text())["dependencies"]["three"]
    assert bundle.startswith(f"/* three.js {pinned} ")


def test_symlinks_out_of_the_served_folder_are_not_followed(viewer_folder, tmp_path):
    outside = tmp_path / "outside"
    shutil.copytree(viewer_folder / "synthesis" / "ok", outside / "secret")
    served = tmp_path / "served"
    shutil.copytree(viewer_folder / "real", served / "real")
    (served / "linked").symlink_to(outside / "secret", target_is_directory=True)  # a folder link out
    shutil.copytree(viewer_folder / "synthesis" / "ok", served / "tampered")
    clip = next((served / "tampered" / "ok").glob("*.npz"))
    clip.unlink()
    clip.symlink_to(next((outside / "secret" / "ok").glob("*.npz")))  # a clip file link out
    cat = build_catalog([served])
    folders = {e.dataset.name for e in cat.entries}
    assert folders == {"real"}
    assert any("tampered" in w and "outside" in w for w in cat.warnings)


def test_it_listens_on_this_machine_only_unless_told(viewer_folder):
    with ViewerThread(build_catalog([viewer_folder / "real"])) as srv:
        assert srv.server.server_address[0] == "127.0.0.1" and srv.url.startswith("http://127.0.0.1:")


def test_a_sequence_clip_gets_the_field_of_the_gesture_each_frame_belongs_to(viewer_folder, tmp_path):
    from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec

    served = tmp_path / "served"
    shutil.copytree(viewer_folder / "real", served / "real")
    ds = load_dataset(served / "real")
    for g, m in fit_models(ds, ["ok", "paper"], "krr", spec=FeatureSpec()).items():  # one run: one standardiser
        m.save(served / "checkpoints" / g / "krr")
    ok, paper = (next(c for c in ds.clips if c.label == g).keypoints for g in ("ok", "paper"))
    ok, paper = ok[np.isfinite(ok).all(axis=(1, 2))], paper[np.isfinite(paper).all(axis=(1, 2))]  # valid frames
    segments = ["ok"] * len(ok) + ["return"] * 3 + ["paper"] * len(paper)
    keypoints = np.concatenate([ok, np.repeat(ok[-1:], 3, axis=0), paper])
    seq = Clip("seq_000", "ok+paper", np.ones(len(segments), bool), keypoints=keypoints,
               provenance={"source": "sequence"}, extra={"segment_label": np.array(segments)})
    save_dataset(Dataset([seq], ["ok+paper"]), served / "sequence" / "trajectories")
    cat = build_catalog([served])
    entry = next(e for e in cat.entries if e.label == "ok+paper")
    assert entry.kind == "synthesised"
    with ViewerThread(cat) as srv:
        plane = json.loads(get(srv, f"/api/clips/{entry.index}/plane")[2])
    assert [f["gesture"] for f in plane["fields"]] == ["ok", "paper"]
    assert plane["frame_field"] == [0] * len(ok) + [-1] * 3 + [1] * len(paper)
    assert len(plane["trajectory"]) == len(segments)
    a, b = (np.asarray(f["arrows"]) for f in plane["fields"])
    assert a.shape == b.shape == (15 * 15, 2) and np.abs(a - b).max() > 1e-3  # two different fields


def _get_with_host(srv, path, host_header):
    host, port = srv.server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=30)
    conn.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
    conn.putheader("Host", host_header)
    conn.endheaders()
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, body


def test_a_page_that_rebinds_its_name_to_this_machine_is_refused(served):
    """DNS rebinding: a page of evil.example whose name now resolves to 127.0.0.1 sends
    Host: evil.example -- refused (421) before any clip or folder is named; our own names pass."""
    from smashg_torch.viewer.server import host_allowed

    _, _, srv = served
    port = srv.server.server_address[1]
    for bad in (f"evil.example:{port}", "evil.example", f"127.0.0.1:{port + 1}", f"localhost.evil.example:{port}"):
        status, body = _get_with_host(srv, "/api/clips", bad)
        assert status == 421 and b"clip" not in body, bad
    for good in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"):
        status, body = _get_with_host(srv, "/api/clips", good)
        assert status == 200 and json.loads(body), good
    assert host_allowed(None, "127.0.0.1", port)  # HTTP/1.0 tools send no Host
    assert host_allowed("myhost:8080", "myhost", 8080) and not host_allowed("myhost:8080", "other", 8080)


def test_half_sent_requests_time_out_and_connections_are_capped(viewer_folder, monkeypatch):
    import socket
    import time

    from smashg_torch.viewer import server as viewer_server

    monkeypatch.setattr(viewer_server._Handler, "timeout", 0.5)
    monkeypatch.setattr(viewer_server, "MAX_CONNECTIONS", 3)
    with ViewerThread(build_catalog([viewer_folder / "real"]), port=0) as srv:
        address = srv.server.server_address[:2]
        held = [socket.create_connection(address, timeout=5) for _ in range(3)]
        for s in held:
            s.sendall(b"GET /api/info HTTP/1.1\r\n")  # and never the rest
        time.sleep(0.1)
        extra = socket.create_connection(address, timeout=5)
        assert extra.recv(100) == b""  # over the cap: closed at once
        extra.close()
        t0 = time.monotonic()
        for s in held:  # each half-sent request is closed after the timeout
            assert s.recv(100) == b""
        assert time.monotonic() - t0 < 3
        for s in held:
            s.close()
        time.sleep(0.1)
        assert get(srv, "/api/info")[0] == 200  # and the viewer serves again


def test_a_slow_fit_of_one_clip_does_not_hold_up_another(served, monkeypatch):
    """One clip's IK running (held here until released) while another clip, fitted before, is
    asked for: it is answered at once from memory."""
    import threading
    import time

    folder, cat, srv = served
    slow, quick = [e for e in cat.entries if e.kind == "real"][:2]
    meshes = Meshes(write_cache=False)
    meshes.mesh(quick)
    release, started = threading.Event(), threading.Event()
    real_fit = meshes._fit

    def held_fit(entry):
        started.set()
        release.wait(30)
        return real_fit(entry)

    monkeypatch.setattr(meshes, "_fit", held_fit)
    t = threading.Thread(target=meshes.mesh, args=(slow,))
    t.start()
    assert started.wait(30)
    t0 = time.monotonic()
    done = []
    q = threading.Thread(target=lambda: done.append(meshes.mesh(quick)))
    q.start()
    q.join(5)
    waited = time.monotonic() - t0
    release.set()
    t.join(60)
    q.join(60)
    assert done and waited < 5, f"a fitted clip waited {waited:.1f} s behind another clip's fit"


def test_the_mesh_memory_is_bounded(served):
    folder, cat, srv = served
    entries = [e for e in cat.entries][:3]
    one = len(Meshes(write_cache=False).mesh(entries[0]))
    meshes = Meshes(write_cache=False, memory_bytes=int(1.5 * one))
    for e in entries:
        meshes.mesh(e)
    assert 0 < meshes.memory_used() <= 1.5 * one
    assert list(meshes._memory) == [entries[-1].index]  # the least recently asked for went first


def test_a_clip_longer_than_the_viewer_shows_is_skipped_with_a_warning(tmp_path):
    from smashg_torch.data.dataset import Clip, Dataset, save_dataset
    from smashg_torch.viewer.catalog import MAX_FRAMES

    rng = np.random.default_rng(0)
    base = rng.normal(size=(1, 21, 3)) * 0.05
    long = Clip("long", "ok", np.ones(MAX_FRAMES + 1, bool), keypoints=np.repeat(base, MAX_FRAMES + 1, 0))
    short = Clip("short", "ok", np.ones(30, bool), keypoints=np.repeat(base, 30, 0))
    save_dataset(Dataset([long, short], ["ok"]), tmp_path / "d")
    cat = build_catalog([tmp_path])
    assert [e.clip.name for e in cat.entries] == ["short"]
    assert any("long" in w and f"{MAX_FRAMES + 1} frames" in w for w in cat.warnings), cat.warnings


def test_faces_come_from_a_cache_file_without_loading_the_hand_model(served):
    """A page whose meshes are cached shows a hand without torch or the hand model loading: the
    faces travel in the cache file too, and are the model's own."""
    folder, cat, srv = served
    entry = next(e for e in cat.entries if e.kind == "real" and e.label == "scissors")
    fitted = Meshes()
    fitted.mesh(entry)  # writes the cache, faces included
    fresh = Meshes()
    assert fresh.faces([entry]) == fitted.faces()
    assert fresh._model is None, "the hand model was loaded for faces a cache file holds"
