"""Scale-out on a local Ray (the extra 'ray'; smashg_torch/scale/): extract --ray and evaluate
ray= give the plain runs' outputs, a bad video is reported without losing the others, --resume
goes on from the journal, a killed actor loses no finished video. One Ray for the module
(2 CPUs, no dashboard), shut down at its end. CI installs the extra and sets
SMASHG_REQUIRE_RAY=1, so these tests run there instead of skipping."""
import json
import os
import signal
import threading
import time

import cv2
import numpy as np
import pytest
from conftest import FIXTURES
from support.videos import moving_photo_frames, write_video

from smashg_torch.data import load_dataset
from smashg_torch.errors import SmashgError
from smashg_torch import evaluate
from smashg_torch.cli import user_errors
from smashg_torch.config import compose, precheck
from smashg_torch.extract import main as extract_main


def evaluate_main(argv):
    """``python -m smashg_torch.evaluate ARGV`` in this process (Hydra's main reads sys.argv)."""
    precheck("evaluate", argv)
    user_errors(evaluate.run)(compose("evaluate", argv), echo=False)

if os.environ.get("SMASHG_REQUIRE_RAY"):
    import ray  # noqa: F401  (CI: the extra must be there)
else:
    pytest.importorskip("ray")

N_FRAMES = 12


@pytest.fixture(scope="module")
def ray_session():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """<gesture>/<clip>.mp4: three good videos (one a right hand) and, apart, a black one."""
    root = tmp_path_factory.mktemp("ray_videos")
    frames = moving_photo_frames(cv2.imread(str(FIXTURES / "handSrc.jpg")), N_FRAMES)
    good = root / "good"
    for rel, fr in (("ok/a.mp4", frames), ("ok/b.mp4", [cv2.flip(f, 1) for f in frames]), ("paper/c.mp4", frames[::-1])):
        (good / rel).parent.mkdir(parents=True, exist_ok=True)
        write_video(good / rel, fr)
    return {"good": good, "black": np.zeros_like(frames[0]), "frames": frames}


def extract(*args):
    extract_main([str(a) for a in args])


def assert_same_dataset(a, b, ignore=()):
    """The clips of datasets ``a`` and ``b``: the same names, keypoints (1e-5), masks, arrays and
    provenance (but the keys in ``ignore``)."""
    da, db = load_dataset(a), load_dataset(b)
    assert [(c.label, c.name) for c in da.clips] == [(c.label, c.name) for c in db.clips]
    for x, y in zip(da.clips, db.clips):
        np.testing.assert_allclose(x.keypoints, y.keypoints, atol=1e-5)
        assert np.array_equal(x.mask, y.mask)
        assert {k: v for k, v in x.provenance.items() if k not in ignore} == \
            {k: v for k, v in y.provenance.items() if k not in ignore}
        assert sorted(x.extra) == sorted(y.extra)


@pytest.fixture(scope="module")
def plain(videos, tmp_path_factory):
    out = tmp_path_factory.mktemp("plain") / "ds"
    extract(videos["good"], "--out", out, "--backend", "mediapipe-lite")
    return out


def test_extract_on_ray_equals_the_plain_run(ray_session, videos, plain, tmp_path):
    out = tmp_path / "ray"
    extract(videos["good"], "--out", out, "--backend", "mediapipe-lite", "--ray", "local", "--workers", "2")
    assert_same_dataset(plain, out)
    assert not (tmp_path / "ray.partial").exists()  # the journal is gone once OUT is written


def test_a_bad_video_is_reported_and_resume_goes_on_from_the_journal(ray_session, videos, plain, tmp_path, capsys):
    src = tmp_path / "src"
    for p in videos["good"].rglob("*.mp4"):
        (src / p.parent.name).mkdir(parents=True, exist_ok=True)
        os.link(p, src / p.parent.name / p.name)
    write_video(src / "ok" / "zz_black.mp4", [videos["black"]] * 4)
    out = tmp_path / "ds"
    with pytest.raises(SystemExit) as exc:
        extract(src, "--out", out, "--backend", "mediapipe-lite", "--ray", "local")
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "ok/zz_black" in err and "--resume" in err  # named as label/video
    assert not out.exists()
    journal = tmp_path / "ds.partial"
    done = sorted(p.name.split("-")[1] for p in journal.iterdir() if (p / "source.json").is_file())
    assert done == ["a", "b", "c"]  # the good videos were kept
    # a journalled video is not extracted again: spoil the good files, resume still succeeds
    for p in src.rglob("[abc].mp4"):
        p.unlink()
        p.write_bytes(b"not a video")
    extract(src, "--out", out, "--backend", "mediapipe-lite", "--ray", "local", "--resume", "--skip-bad")
    assert_same_dataset(plain, out, ignore=("source",))  # the same videos, linked into another folder
    assert not journal.exists()
    # and a finished OUT is a journal too: --resume with one new video extracts only that one
    write_video(src / "paper" / "d.mp4", videos["frames"])
    extract(src, "--out", out, "--backend", "mediapipe-lite", "--ray", "local", "--resume", "--skip-bad")
    assert sorted(c.name for c in load_dataset(out).clips) == ["a", "b", "c", "d"]


def _kill_one_worker(journal, killed):
    """Once the first video is in the journal, SIGKILL one of the actors' processes."""
    import psutil

    deadline = time.time() + 120
    while time.time() < deadline and not killed:
        if journal.is_dir() and any((p / "source.json").is_file() for p in journal.iterdir()):
            for proc in psutil.process_iter(["cmdline"]):
                if "SourceWorker" in " ".join(proc.info["cmdline"] or []):
                    os.kill(proc.pid, signal.SIGKILL)
                    killed.append(proc.pid)
                    return
        time.sleep(0.05)


def test_a_killed_actor_loses_no_finished_video(ray_session, videos, plain, tmp_path):
    src = tmp_path / "src"
    for k in range(4):  # more videos than actors, so the kill lands mid-run
        for p in videos["good"].rglob("*.mp4"):
            (src / p.parent.name).mkdir(parents=True, exist_ok=True)
            os.link(p, src / p.parent.name / f"{p.stem}{k}.mp4")
    out = tmp_path / "ds"
    killed: list[int] = []
    killer = threading.Thread(target=_kill_one_worker, args=(tmp_path / "ds.partial", killed), daemon=True)
    killer.start()
    extract(src, "--out", out, "--backend", "mediapipe-lite", "--ray", "local", "--workers", "1")
    killer.join(timeout=5)
    assert killed, "no actor was killed: the test did not test anything"
    clips = load_dataset(out).clips
    assert sorted(c.name for c in clips) == sorted(f"{s}{k}" for s in "abc" for k in range(4))
    ref = {c.name: c for c in load_dataset(plain).clips}
    for c in clips:
        np.testing.assert_allclose(c.keypoints, ref[c.name[0]].keypoints, atol=1e-5)


@pytest.fixture(scope="module")
def two_clips(tmp_path_factory):
    """The built-in generator's data, 2 clips per gesture: the least two folds can split."""
    from smashg_torch.data.synthetic import write_builtin_dataset

    root = tmp_path_factory.mktemp("two_clips") / "builtin"
    write_builtin_dataset(root, n_clips=2, seed=5)
    return root


def test_evaluate_on_ray_equals_the_plain_run(ray_session, two_clips, tmp_path):
    common = ["model=krr", f"data.path={two_clips}", "data.generate=false", "folds=2", "validity=false",
              "rollouts=false", "progress=false", "k=2"]
    evaluate_main(common + [f"out={tmp_path / 'plain'}", "jobs=1"])
    evaluate_main(common + [f"out={tmp_path / 'ray'}", "ray=local"])
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("plain", "ray"))
    for m in (a, b):
        m.pop("timing", None)
        m.pop("machine", None)
    assert a == b


def test_train_all_gestures_on_ray_writes_the_plain_runs_checkpoints(ray_session, two_clips, tmp_path):
    from smashg_torch import train
    from smashg_torch.config import compose

    def train_main(argv):
        precheck("train", argv)
        user_errors(train.run)(compose("train", argv))

    common = ["model=krr", "gesture=all", f"data.path={two_clips}", "data.generate=false", "data.holdout=1"]
    train_main(common + [f"checkpoint_dir={tmp_path / 'plain'}"])
    train_main(common + [f"checkpoint_dir={tmp_path / 'ray'}", "ray=local"])
    plain = sorted(p.relative_to(tmp_path / "plain") for p in (tmp_path / "plain").rglob("model.npz"))
    assert len(plain) == 6 and plain == sorted(p.relative_to(tmp_path / "ray") for p in (tmp_path / "ray").rglob("model.npz"))
    for rel in plain:
        a, b = np.load(tmp_path / "plain" / rel), np.load(tmp_path / "ray" / rel)
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
        ja, jb = (json.loads((tmp_path / d / rel.parent / "model.json").read_text()) for d in ("plain", "ray"))
        for j in (ja, jb):
            j.pop("run_id")
            j["info"].pop("dataset", None)
        assert ja == jb


@pytest.fixture(scope="module")
def pose_url(ray_session):
    """The pose server on Ray Serve (one replica, the lite model, a token), on a free port."""
    import socket

    from smashg_torch.scale.serve import deploy, shutdown

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = deploy(ray_session, replicas=1, host="127.0.0.1", port=port, model="lite", token="s3cret", max_pixels=1000 * 1000)
    yield url
    shutdown()


def test_ray_serve_answers_as_the_local_backend_and_keeps_the_limits(pose_url, videos):
    from smashg_torch.pose.backend import make_backend
    from smashg_torch.pose.remote import RemoteError

    local = make_backend("mediapipe-lite", tracking=False)
    remote = make_backend("rayserve", server=pose_url, token="s3cret")
    frames = videos["frames"][::4] + [videos["black"]]
    for frame in frames:
        a, b = local.estimate(frame), remote.estimate(frame)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_allclose(b.world_landmarks, a.world_landmarks, atol=1e-6)
            np.testing.assert_allclose(b.image_landmarks, a.image_landmarks, atol=1e-4)
    assert sum(remote.estimate(f) is not None for f in frames) == len(frames) - 1  # hands found; none in black
    # a PNG whose header claims 2000x2000 pixels is refused before it is decoded
    big = bytearray(cv2.imencode(".png", videos["black"])[1].tobytes())
    big[16:24] = (2000).to_bytes(4, "big") * 2
    status, body = remote._post(bytes(big))
    assert status == 400 and b"bad_image" in body and b"outside the limits" in body
    status, body = remote._post(b"GIF89a not an image")
    assert status == 400 and b"not a JPEG or PNG" in body
    wrong = make_backend("rayserve", server=pose_url, token="guess")
    with pytest.raises(RemoteError, match="HTTP 401"):
        wrong.estimate(frames[0])


def test_extract_through_ray_serve_equals_the_local_backend(pose_url, videos, tmp_path):
    plain, served = tmp_path / "plain", tmp_path / "served"
    video = next(videos["good"].rglob("a.mp4"))
    extract(video, "--out", plain, "--label", "ok", "--backend", "mediapipe-lite", "--no-tracking")
    extract(video, "--out", served, "--label", "ok", "--backend", "rayserve", "--server", pose_url, "--token", "s3cret",
            "--no-tracking")
    assert_same_dataset(plain, served, ignore=("backend", "server"))
