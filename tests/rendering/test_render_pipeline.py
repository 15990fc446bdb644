"""Rendering: mesh frames (GL and matplotlib), skeletons through the same camera, video
outputs written all-or-nothing, and fit + render end to end (the render command:
tests/commands/test_render_command.py)."""
import cv2
import numpy as np
import pytest

from smashg_torch.data.synthetic import make_clip
from smashg_torch.layout import BONES
from smashg_torch.rendering import (Camera, MeshRenderer, RenderError, VideoOutputs, render_clip_video,
                                    render_sequence, render_skeleton, side_by_side)
from smashg_torch.rendering.skeleton import background

SIZE = (640, 480)
#: a webcam-like camera at the origin (principal point off-centre, to catch axis flips)
CAMERA = Camera(640, 480, 600.0, 600.0, 300.0, 262.0, znear=0.05, zfar=5.0)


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


# --- fit + render -------------------------------------------------------------------------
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
