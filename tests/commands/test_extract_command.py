"""Video/images -> dataset through the command (python -m smashg_torch.extract, its main() and a
subprocess), on videos made here from the real photo tests/fixtures/handSrc.jpg moved about; the
library's own tests: tests/pose/test_extract.py and test_filters.py."""
import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from conftest import FIXTURES, ROOT
from support.datasets import assert_intact, small_dataset
from support.videos import moving_photo_frames, moving_photo_transforms, write_video

from smashg_torch.data import load_dataset
from smashg_torch.extract import main
from smashg_torch.pose.extract import write_dataset
from smashg_torch.pose.filters import jitter
from smashg_torch.pose.server import ServerThread

PHOTO = FIXTURES / "handSrc.jpg"
REFERENCE = FIXTURES / "handSrc_mediapipe.json"
N_FRAMES = 48
SHORT_GAP = (10, 12)  # black frames 10, 11: interpolated with --max-gap 3
LONG_GAP = (25, 32)  # black frames 25..31: longer than --max-gap 3


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("videos")
    photo = cv2.imread(str(PHOTO))
    frames = moving_photo_frames(photo, N_FRAMES)
    gaps = [f.copy() for f in frames]
    for a, b in (SHORT_GAP, LONG_GAP):
        for k in range(a, b):
            gaps[k][:] = 0
    paths = {
        "moving": write_video(root / "moving.mp4", frames),
        "flipped": write_video(root / "flipped.mp4", [cv2.flip(f, 1) for f in frames]),
        "gaps": write_video(root / "gaps.mp4", gaps),
        "black": write_video(root / "black.mp4", [np.zeros_like(frames[0])] * 6),
    }
    cap = cv2.VideoCapture(str(paths["moving"]))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    cap.release()
    return paths


def extract(*args):
    main([str(a) for a in args])


@pytest.fixture(scope="module")
def moving_clip(videos, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "moving"
    extract(videos["moving"], "--out", out, "--label", "ok")
    ds = load_dataset(out)
    assert len(ds.clips) == 1
    return ds.clips[0]


def test_video_becomes_a_loadable_clip(moving_clip):
    c = moving_clip
    assert c.label == "ok" and c.fps == pytest.approx(30.0)
    assert c.keypoints.shape[1:] == (21, 3)
    p = c.provenance
    assert p["source_sampled_frames"] == N_FRAMES
    assert p["source_detected_frames"] >= 0.95 * N_FRAMES, p["source_detected_frames"]
    assert c.mask.mean() >= 0.95 and len(c) >= 0.95 * N_FRAMES
    for key, shape in [("image_keypoints", (len(c), 21, 3)), ("presence", (len(c),)), ("handedness_score", (len(c),)),
                       ("interpolated", (len(c),)), ("frame_index", (len(c),))]:
        assert c.extra[key].shape == shape, key
    v = c.mask
    assert (c.extra["presence"][v & ~c.extra["interpolated"]] > 0.5).all()
    # world landmarks in metres: wrist to middle-finger base about 9 cm in every frame
    length = np.linalg.norm(c.keypoints[v, 9] - c.keypoints[v, 0], axis=1)
    assert ((length > 0.06) & (length < 0.12)).all(), length
    # image landmarks in pixels: where MediaPipe put them on the photo, moved as the photo was moved
    # (the wrist and thumb base sit at the photo's edge where the arm is cut off: left out)
    ref = np.array(json.loads(REFERENCE.read_text())["full"]["image_landmarks_px"])[:, :2]
    maps = moving_photo_transforms(N_FRAMES, (640, 480))
    expected = np.stack([ref @ m[:, :2].T + m[:, 2] for m in maps])[c.extra["frame_index"]]
    err = np.linalg.norm(c.extra["image_keypoints"][:, 2:, :2] - expected[:, 2:], axis=-1)[v]
    assert err.mean() < 6.0 and np.median(err.mean(axis=1)) < 5.0, (err.mean(), err.max())
    # the photo's hand is a left hand (MediaPipe's "Right" on an unmirrored image): kept as is
    assert p["original_handedness"] == "left" and not p["mirrored"] and c.handedness == "left"
    assert p["backend"] == "mediapipe" and p["tracking"] and p["image_size"] == [640, 480]


def test_every_and_gesture_folder_layout(videos, tmp_path):
    src = tmp_path / "videos"
    for label in ("ok", "paper"):
        (src / label).mkdir(parents=True)
        os.link(videos["moving"], src / label / "a.mp4")
    out = tmp_path / "ds"
    extract(src, "--out", out, "--every", "4", "--backend", "mediapipe-lite")
    ds = load_dataset(out)
    assert ds.labels == ["ok", "paper"] and [c.label for c in ds.clips] == ["ok", "paper"]
    for c in ds.clips:
        assert c.fps == pytest.approx(7.5) and c.provenance["every"] == 4
        assert c.extra["frame_index"].tolist()[:3] == [0, 4, 8] and len(c) == N_FRAMES // 4


def test_images_folder_and_single_image(tmp_path):
    photo = cv2.imread(str(PHOTO))
    frames = moving_photo_frames(photo, 5)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{i + 1}.png"), f)  # f1 .. f5 (natural order, f10 would sort last)
    extract(folder, "--out", tmp_path / "a", "--label", "ok", "--fps", "10", "--backend", "mediapipe-lite")
    (c,) = load_dataset(tmp_path / "a").clips
    assert len(c) == 5 and c.fps == 10 and c.mask.all()
    extract(PHOTO, "--out", tmp_path / "b", "--label", "paper", "--backend", "mediapipe-lite")
    (c,) = load_dataset(tmp_path / "b").clips
    assert len(c) == 1 and c.label == "paper" and c.mask.all()


def test_short_gaps_interpolated_long_gaps_split_or_masked(videos, tmp_path):
    extract(videos["gaps"], "--out", tmp_path / "split", "--label", "ok", "--max-gap", "3", "--backend", "mediapipe-lite")
    parts = load_dataset(tmp_path / "split").clips
    assert [c.name for c in parts] == ["gaps_part1", "gaps_part2"]
    first, second = parts
    assert first.extra["frame_index"][0] == 0 and first.extra["frame_index"][-1] == LONG_GAP[0] - 1
    assert second.extra["frame_index"][0] == LONG_GAP[1]
    interp = first.extra["interpolated"]
    assert np.flatnonzero(interp).tolist() == list(range(*SHORT_GAP)) == first.provenance["interpolated_frames"]
    assert first.mask.all() and second.mask.all()
    assert first.provenance["long_gaps"] == [[LONG_GAP[0], LONG_GAP[1] - 1]]
    # interpolated frames lie on the line between their neighbours
    a, b = SHORT_GAP[0] - 1, SHORT_GAP[1]
    k = first.keypoints
    assert np.allclose(k[a + 1], k[a] + (k[b] - k[a]) / 3) and np.allclose(k[a + 2], k[a] + 2 * (k[b] - k[a]) / 3)
    assert (first.extra["presence"][interp] == 0).all() and np.isnan(first.extra["handedness_score"][interp]).all()

    extract(videos["gaps"], "--out", tmp_path / "mask", "--label", "ok", "--long-gaps", "mask", "--backend", "mediapipe-lite")
    (c,) = load_dataset(tmp_path / "mask").clips
    assert len(c) == N_FRAMES
    assert np.flatnonzero(~c.mask).tolist() == list(range(*LONG_GAP))
    assert np.isnan(c.keypoints[~c.mask]).all() and np.isfinite(c.keypoints[c.mask]).all()


def test_right_hand_is_mirrored_into_the_left_convention(videos, moving_clip, tmp_path):
    extract(videos["flipped"], "--out", tmp_path / "f", "--label", "ok")
    (c,) = load_dataset(tmp_path / "f").clips
    p = c.provenance
    assert p["original_handedness"] == "right" and p["mirrored"] and c.handedness == "left"
    assert p["handedness_score_mean"] < 0.5 < moving_clip.provenance["handedness_score_mean"]
    # only what the dynamics use is mirrored, and the provenance says so
    assert p["mirrored_arrays"] == ["keypoints"] and moving_clip.provenance["mirrored_arrays"] == []
    # mirrored back, the flipped video's hand (world keypoints) is the original one
    m = moving_clip
    both = c.mask & m.mask
    assert both.sum() >= 0.9 * N_FRAMES
    dist = np.linalg.norm(c.keypoints[both] - m.keypoints[both], axis=-1)
    assert dist.mean() < 0.01, dist.mean()
    # ... but the image landmarks stay where the hand is in the flipped video, so overlays on
    # it land on the hand: x' = W - x of the unflipped video's estimate, y unchanged
    width = p["image_size"][0]
    flipped = np.stack([width - m.extra["image_keypoints"][..., 0], m.extra["image_keypoints"][..., 1]], axis=-1)
    px = np.linalg.norm(c.extra["image_keypoints"][both, :, :2] - flipped[both], axis=-1)
    assert np.median(px) < 8.0, np.median(px)  # measured 4.2 px (MediaPipe is not exactly flip-equivariant)
    unflipped = np.linalg.norm(c.extra["image_keypoints"][both, :, :2] - m.extra["image_keypoints"][both, :, :2], axis=-1)
    assert np.median(unflipped) > 50.0, np.median(unflipped)  # mirrored they would sit on the unflipped hand (205 px off)
    # and MediaPipe's per-frame score is kept as it said it, like the mean
    detected = c.mask & ~c.extra["interpolated"]
    assert np.nanmean(c.extra["handedness_score"][detected]) == pytest.approx(p["handedness_score_mean"], abs=0.05)
    # --no-mirror keeps it a right hand
    extract(videos["flipped"], "--out", tmp_path / "n", "--label", "ok", "--no-mirror", "--every", "8", "--backend", "mediapipe-lite",
            "--handedness", "right")
    (c,) = load_dataset(tmp_path / "n").clips
    assert c.handedness == "right" and not c.provenance["mirrored"]


def test_extract_with_filter_is_smoother(videos, tmp_path):
    extract(videos["moving"], "--out", tmp_path / "raw", "--label", "ok", "--backend", "mediapipe-lite")
    extract(videos["moving"], "--out", tmp_path / "smooth", "--label", "ok", "--backend", "mediapipe-lite", "--filter", "one-euro")
    (raw,) = load_dataset(tmp_path / "raw").clips
    (smooth,) = load_dataset(tmp_path / "smooth").clips
    assert smooth.provenance["filter"]["name"] == "one-euro" and raw.provenance["filter"] == {"name": "none"}
    assert jitter(smooth.keypoints, smooth.mask) < 0.8 * jitter(raw.keypoints, raw.mask)
    assert jitter(smooth.extra["image_keypoints"], smooth.mask) < jitter(raw.extra["image_keypoints"], raw.mask)
    assert np.abs(smooth.keypoints[0] - raw.keypoints[0]).max() == 0  # the first frame passes as is


def test_extract_with_a_skeleton_adapter_maps_the_keypoints(videos, moving_clip, tmp_path):
    from smashg_torch.pose.adapter import SkeletonAdapter

    W = SkeletonAdapter.identity().weights.copy()
    W[:63] *= 1.1
    W[63, 3 * 8 + 2] = 0.01  # the index fingertip 1 cm along the palm frame's z
    adapter = SkeletonAdapter(W, "joint-affine")
    extract(videos["moving"], "--out", tmp_path / "a", "--label", "ok", "--adapter", adapter.save(tmp_path / "a.npz"))
    (clip,) = load_dataset(tmp_path / "a").clips
    assert clip.provenance["skeleton_adapter"]["form"] == "joint-affine"
    assert np.allclose(clip.keypoints, adapter.apply(moving_clip.keypoints), atol=1e-6, equal_nan=True)
    assert np.abs(clip.keypoints - moving_clip.keypoints)[clip.mask].max() > 0.005
    assert np.allclose(clip.extra["image_keypoints"], moving_clip.extra["image_keypoints"], equal_nan=True)


# --- bad input: one line, exit 2, nothing written ---------------------------------------------------------
def _bad(tmp_path, videos):
    text = tmp_path / "notes.mp4"
    text.write_text("not a video")
    return [
        ([tmp_path / "missing.mp4"], "missing.mp4: no such file or folder"),
        ([text], "cannot read it as a video"),
        ([videos["black"]], "no hand found in any of its 6 frames"),
        ([videos["moving"], "--backend", "openpose"], "unknown pose backend 'openpose'"),
        ([videos["moving"], "--backend", "remote"], "--backend remote needs --server"),
        ([videos["moving"], "--every", "0"], "--every must be at least 1"),
        ([videos["gaps"], "--long-gaps", "reject", "--backend", "mediapipe-lite"], "no hand in source frames 25..31"),
        ([videos["moving"], "--label", "a/b"], "invalid label"),
        ([videos["moving"], "--filter", "kalman"], "invalid choice"),
        ([videos["moving"], "--adapter", tmp_path / "none.npz"], "none.npz: skeleton adapter file not found"),
    ]


def test_bad_inputs_are_one_line_and_write_nothing(videos, tmp_path, capsys):
    for i, (args, message) in enumerate(_bad(tmp_path, videos)):
        out = tmp_path / f"out{i}"
        with pytest.raises(SystemExit) as exc:
            extract(*args, "--out", out)
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2, (args, err)
        assert message in err and err.splitlines()[-1].startswith("error:"), (message, err)
        assert "Traceback" not in err and not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".out{i}")]  # no temporary folder left
    # an existing output is not replaced without --overwrite
    (tmp_path / "exists").mkdir()
    with pytest.raises(SystemExit):
        extract(videos["moving"], "--out", tmp_path / "exists")
    assert "already exists" in capsys.readouterr().err


def test_command_line_bad_input_and_refused_server(videos, tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for args, message in [([str(tmp_path / "nope.avi")], "no such file"),
                          ([str(videos["moving"]), "--backend", "remote", "--server", f"127.0.0.1:{port}"], "cannot connect")]:
        r = subprocess.run([sys.executable, "-m", "smashg_torch.extract", *args, "--out", str(tmp_path / "o")], env=env,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and message in r.stderr, r.stderr
        assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
        assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- --overwrite never leaves a torn dataset


def test_overwrite_through_the_command_replaces_the_dataset(videos, tmp_path, capsys):
    out = tmp_path / "ds"
    write_dataset(small_dataset("old"), out)
    with pytest.raises(SystemExit) as exc:  # without --overwrite it is refused
        extract(videos["moving"], "--out", out, "--label", "ok")
    assert exc.value.code == 2
    assert_intact(out, "old")
    extract(videos["moving"], "--out", out, "--label", "ok", "--overwrite")
    ds = load_dataset(out)
    assert [c.label for c in ds.clips] == ["ok"] and [p.name for p in tmp_path.iterdir()] == ["ds"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit):
        extract(videos["moving"], "--out", tmp_path / "file", "--label", "ok", "--overwrite")
    assert "not a folder" in capsys.readouterr().err and (tmp_path / "file").read_text() == "x"


# --- --backend remote: a pose server in this process -------------------------------------------------------
@pytest.fixture(scope="module")
def pose_server():
    with ServerThread(workers=2, threads=1, read_timeout=1.5, max_in_flight=8) as srv:
        yield srv


def test_extract_through_the_server(pose_server, tmp_path):
    video = write_video(tmp_path / "v.mp4", moving_photo_frames(cv2.imread(str(PHOTO)), 12))
    main([str(video), "--out", str(tmp_path / "remote"), "--label", "ok", "--backend", "remote", "--server", pose_server.server])
    main([str(video), "--out", str(tmp_path / "local"), "--label", "ok"])
    (r,) = load_dataset(tmp_path / "remote").clips
    (l,) = load_dataset(tmp_path / "local").clips
    assert r.provenance["backend"] == "remote" and r.provenance["server"] == pose_server.server
    assert len(r) == len(l) == 12 and r.mask.all()
    # JPEG on the wire (quality 95): close to the local result, not equal
    assert np.linalg.norm(r.keypoints - l.keypoints, axis=-1).mean() < 0.005


def test_a_video_longer_than_a_clip_may_hold_becomes_several_clips(videos, tmp_path, monkeypatch):
    """With a clip limit of 20 frames (MAX_CLIP_FRAMES, 100,001 in use), the 48 frames of one
    video become clips of 20, 20 and 8 frames that load and cover the video in order; a
    clip over the limit is refused when saved and when read."""
    import smashg_torch.data.dataset as dataset_module
    import smashg_torch.pose.extract as extract_module
    from smashg_torch.data.dataset import Clip, save_clip
    from smashg_torch.errors import DatasetError

    monkeypatch.setattr(extract_module, "MAX_CLIP_FRAMES", 20)
    monkeypatch.setattr(dataset_module, "MAX_CLIP_FRAMES", 20)
    extract(videos["moving"], "--out", tmp_path / "cut", "--label", "ok", "--backend", "mediapipe-lite")
    clips = load_dataset(tmp_path / "cut").clips
    assert [len(c) for c in clips] == [20, 20, 8]
    assert np.concatenate([c.extra["frame_index"] for c in clips]).tolist() == list(range(N_FRAMES))
    with pytest.raises(DatasetError, match="21 frames, more than a clip may hold"):
        save_clip(Clip("long", "ok", np.ones(21, bool), keypoints=np.zeros((21, 21, 3))), tmp_path / "long.npz")
    monkeypatch.setattr(dataset_module, "MAX_CLIP_FRAMES", 30)
    save_clip(Clip("long", "ok", np.ones(21, bool), keypoints=np.zeros((21, 21, 3))), tmp_path / "long.npz")
    monkeypatch.setattr(dataset_module, "MAX_CLIP_FRAMES", 20)
    with pytest.raises(DatasetError, match="more than a clip may hold"):
        dataset_module.load_clip(tmp_path / "long.npz")
