"""Rendering: mesh frames (GL and matplotlib), skeletons through the same camera, video
outputs written all-or-nothing, the render command's bad input, and fit + render end to end."""
import importlib.util
import os
import subprocess
import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from smashg_torch import render as render_cmd
from smashg_torch.data import Clip, Dataset, save_dataset
from smashg_torch.data.dataset import save_clip
from smashg_torch.data.synthetic import make_clip
from smashg_torch.layout import BONES
from smashg_torch.rendering import (Camera, MeshRenderer, RenderError, VideoOutputs, render_clip_video,
                                    render_sequence, render_skeleton, side_by_side)
from smashg_torch.rendering.skeleton import background

ROOT = Path(__file__).resolve().parents[1]
SIZE = (640, 480)
#: a webcam-like camera at the origin (principal point off-centre, to catch axis flips)
CAMERA = Camera(640, 480, 600.0, 600.0, 300.0, 262.0, znear=0.05, zfar=5.0)
HAVE_IK = importlib.util.find_spec("smashg_torch.ik") is not None


def ellipsoid(centre=(0.03, -0.02, 0.5), radii=(0.04, 0.09, 0.015), n=24):
    """A hand-sized closed mesh (UV sphere, outward faces): vertices (V, 3), faces (F, 3)."""
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    verts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * radii + centre
    m, faces = 2 * n, []
    idx = lambda i, j: 1 + i * m + (j % m)  # noqa: E731
    for j in range(m):
        faces.append((0, idx(0, j + 1), idx(0, j)))
        faces.append((len(verts) - 1, idx(n - 2, j), idx(n - 2, j + 1)))
        for i in range(n - 2):
            faces += [(idx(i, j), idx(i, j + 1), idx(i + 1, j)), (idx(i + 1, j), idx(i, j + 1), idx(i + 1, j + 1))]
    return verts, np.asarray(faces, dtype=np.int64)


def foreground(frame):
    return np.abs(frame.astype(int) - background((frame.shape[1], frame.shape[0])).astype(int)).sum(-1) > 30


def check_mesh_frame(renderer):
    verts, faces = ellipsoid()
    renderer.set_camera(CAMERA)
    frame = renderer.render(verts, faces)
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    fg = foreground(frame)
    assert 0.02 < fg.mean() < 0.40, f"mesh covers {fg.mean():.1%} of the frame"
    ys, xs = np.nonzero(fg)
    (u, v), _ = CAMERA.project(verts.mean(axis=0))
    assert abs(xs.mean() - u) < 8 and abs(ys.mean() - v) < 8, (xs.mean(), ys.mean(), u, v)
    # shaded, not a flat silhouette
    assert frame[fg].std(axis=0).max() > 3


@pytest.fixture(scope="module")
def gl_renderer():
    renderer = MeshRenderer(SIZE, "auto")
    if renderer.backend == "matplotlib":
        renderer.close()
        pytest.skip(f"no GL backend can be created here: {'; '.join(renderer.notes)}")
    yield renderer
    renderer.close()


def test_gl_mesh_frame(gl_renderer):
    check_mesh_frame(gl_renderer)


def test_matplotlib_mesh_frame():
    with MeshRenderer(SIZE, "matplotlib") as renderer:
        assert renderer.backend == "matplotlib"
        check_mesh_frame(renderer)


def test_bad_mesh_and_backend():
    with pytest.raises(RenderError, match="unknown backend"):
        MeshRenderer(SIZE, "vulkan")
    with MeshRenderer(SIZE, "matplotlib") as renderer:
        verts, faces = ellipsoid()
        verts[3] = np.nan
        with pytest.raises(RenderError, match="NaN"):
            renderer.render(verts, faces)
        with pytest.raises(RenderError, match="faces"):
            renderer.render(ellipsoid()[0], faces + 10_000)


def test_skeleton_marks_keypoints(rng):
    from conftest import random_hand

    kp = random_hand(rng) + np.array([0.0, 0.0, 0.5])
    frame = render_skeleton(kp, CAMERA)
    uv, _ = CAMERA.project(kp)
    fg = foreground(frame)
    for u, v in np.round(uv).astype(int):
        assert fg[v, u], f"no mark at keypoint pixel ({u}, {v})"
    # points far from every bone stay background
    assert fg.mean() < 0.1
    # the midpoint of every bone is drawn too
    for p, c in BONES:
        u, v = np.round((uv[p] + uv[c]) / 2).astype(int)
        assert fg[v - 1:v + 2, u - 1:u + 2].any()
    with pytest.raises(RenderError, match="NaN"):
        render_skeleton(np.full((21, 3), np.nan), CAMERA)
    empty = render_skeleton(None, CAMERA)
    assert empty.shape == (480, 640, 3)
    both = side_by_side(frame, empty, labels=("a", "b"))
    assert both.shape == (480, 1284, 3)


def frames_of(path):
    cap = cv2.VideoCapture(str(path))
    n, size = 0, None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        n, size = n + 1, (img.shape[1], img.shape[0])
    cap.release()
    return n, size


def test_video_outputs_roundtrip(tmp_path):
    out = tmp_path / "v.mp4"
    with VideoOutputs(out, tmp_path / "v.gif", tmp_path / "frames", fps=12) as video:
        for i in range(7):
            frame = np.zeros((48, 64, 3), np.uint8)
            frame[:, : 8 * (i + 1)] = (200, 80, 40)
            video.write(frame)
    assert frames_of(out) == (7, (64, 48))
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [f"frame_{i:05d}.png" for i in range(7)]
    from PIL import Image

    with Image.open(tmp_path / "v.gif") as gif:
        assert gif.n_frames == 7 and gif.size == (64, 48)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "v.gif", "v.mp4"]  # no temporaries left


def test_failure_leaves_nothing(tmp_path):
    verts, faces = ellipsoid()
    seq = np.repeat(verts[None], 6, axis=0)
    seq[4, 10] = np.nan  # a valid frame whose mesh is broken, after a few good frames
    with pytest.raises(RenderError, match="frame 4"):
        render_sequence(seq, faces, mp4=tmp_path / "new" / "a.mp4", gif=tmp_path / "a.gif", frames_dir=tmp_path / "f",
                        size=(160, 120), backend="matplotlib")
    assert list(tmp_path.iterdir()) == []  # no temporaries, and the folder made for the mp4 is gone
    # the same frame marked invalid is drawn empty instead
    mask = np.ones(6, bool)
    mask[4] = False
    res = render_sequence(seq, faces, mask=mask, mp4=tmp_path / "a.mp4", size=(160, 120), backend="matplotlib")
    assert res.n_frames == 6 and frames_of(tmp_path / "a.mp4") == (6, (160, 120))


def run_cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "smashg_torch.render", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


def clip_file(tmp_path, n=6):
    clip = make_clip("ok", np.random.default_rng(0))
    clip = Clip("ok_test", "ok", clip.mask[:n], keypoints=clip.keypoints[:n], fps=clip.fps)
    return save_clip(clip, tmp_path / "in" / "ok_test.npz")


def test_cli_bad_inputs(tmp_path):
    src = clip_file(tmp_path)
    out = tmp_path / "out"
    cases = [
        ([tmp_path / "missing.npz", "--out", out / "a.mp4"], "not found"),
        ([src, "--out", out / "a.mp4", "--backend", "vulkan"], "unknown backend"),
        ([src, "--out", out / "a.mp4", "--size", "640"], "--size"),
        ([src, "--out", out / "a.mp4", "--size", "641x480"], "even"),
        ([src, "--out", out / "a.avi"], ".mp4"),
        ([tmp_path / "in", "--out", out / "a.mp4"], "not a dataset"),
        ([src, "--gif"], "needs --out"),
    ]
    for args, message in cases:
        r = run_cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], (args, r.stderr)
        assert not out.exists()


def test_cli_explicit_gl_backend_missing(tmp_path):
    probe = subprocess.run([sys.executable, "-c", "from smashg_torch.rendering import MeshRenderer; MeshRenderer((64, 48), 'osmesa')"],
                           capture_output=True, text=True, cwd=ROOT, timeout=60)
    if probe.returncode == 0:
        pytest.skip("OSMesa works here, so it cannot stand for a missing GL backend")
    r = run_cli(clip_file(tmp_path), "--out", tmp_path / "out" / "a.mp4", "--backend", "osmesa")
    assert r.returncode == 2 and r.stderr.strip().startswith("error: backend 'osmesa' is not available"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


# --- fit + render -------------------------------------------------------------------------
def capsule_mesh(kp, radius=0.007, sides=8):
    """A stand-in hand mesh: an 8-sided tube along every bone (vertices (V, 3), faces (F, 3))."""
    verts, faces = [], []
    for p, c in BONES:
        a, b = kp[p], kp[c]
        d = (b - a) / np.linalg.norm(b - a)
        e1 = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
        ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
        base = sum(len(v) for v in verts)
        verts.append(np.concatenate([a + ring, b + ring]))
        for j in range(sides):
            k = (j + 1) % sides
            faces += [(base + j, base + k, base + sides + j), (base + k, base + sides + k, base + sides + j)]
    return np.concatenate(verts), np.asarray(faces)


@pytest.fixture
def standin_ik(monkeypatch):
    """A stand-in smashg_torch.ik (the 'fit' is a tube mesh around the keypoints), so that the
    command's clip path is tested whatever the real fit does."""
    ik = types.ModuleType("smashg_torch.ik")

    def fit_keypoints(keypoints, mask, hand=None, **kw):
        return {"target_keypoints": keypoints, "mask": mask}

    def poses_to_mesh(poses, device="cpu", hand=None):
        kp = np.asarray(poses["target_keypoints"])
        meshes = [capsule_mesh(k) if m else (np.full((20 * 16, 3), np.nan), None) for k, m in zip(kp, poses["mask"])]
        faces = next(f for _, f in meshes if f is not None)
        return np.stack([v for v, _ in meshes]), faces, kp

    ik.fit_keypoints, ik.poses_to_mesh = fit_keypoints, poses_to_mesh
    monkeypatch.setitem(sys.modules, "smashg_torch.ik", ik)
    import smashg_torch

    monkeypatch.setattr(smashg_torch, "ik", ik, raising=False)


def test_cli_dataset_clip_with_standin_fit(tmp_path, standin_ik, capsys):
    clip = make_clip("ok", np.random.default_rng(3))
    n = 5
    short = Clip("ok_short", "ok", clip.mask[:n], keypoints=clip.keypoints[:n], fps=clip.fps)
    save_dataset(Dataset([short], ["ok"]), tmp_path / "data")
    out = tmp_path / "out" / "ok.mp4"
    code = render_cmd.main([str(tmp_path / "data"), "--clip", "ok_short", "--out", str(out), "--gif",
                            "--side-by-side", "--size", "320x240", "--backend", "matplotlib"])
    assert code == 0
    assert frames_of(out) == (n, (644, 240))
    assert (tmp_path / "out" / "ok.gif").is_file()
    assert "backend matplotlib" in capsys.readouterr().out


@pytest.mark.skipif(not HAVE_IK, reason="smashg_torch.ik is not in this checkout")
def test_end_to_end_fit_and_render(tmp_path):
    clip = make_clip("ok", np.random.default_rng(0))
    n = 4
    res = render_clip_video(clip.keypoints[:n], clip.mask[:n], tmp_path / "ok.mp4", size=(320, 240),
                            fps=clip.fps, backend="auto")
    assert frames_of(tmp_path / "ok.mp4") == (n, (644, 240))
    assert res.n_frames == n and res.fit_seconds > 0
    # the mesh half is not empty
    cap = cv2.VideoCapture(str(tmp_path / "ok.mp4"))
    ok, img = cap.read()
    cap.release()
    assert ok and foreground(img[:, 324:, ::-1]).mean() > 0.01


@pytest.mark.skipif(not HAVE_IK, reason="smashg_torch.ik is not in this checkout")
def test_cli_renders_poses_file(tmp_path, capsys):
    from smashg_torch.ik import fit_keypoints, save_poses

    clip = make_clip("paper", np.random.default_rng(1))
    save_poses(tmp_path / "POSES.npz", fit_keypoints(clip.keypoints[:6], clip.mask[:6], iters=5))
    out = tmp_path / "p.mp4"
    code = render_cmd.main([str(tmp_path / "POSES.npz"), "--out", str(out), "--size", "320x240", "--max-frames", "3"])
    assert code == 0 and frames_of(out) == (3, (320, 240))
    assert "wrote" in capsys.readouterr().out
