"""The live recogniser: onset, confidence, a decision on a known clip before it ends; run_live over a stream."""
import numpy as np
import pytest

from smashg_torch.analysis.live import LiveRecogniser, LiveSettings, confidence, hand_keypoints, load_gesture_models, run_live
from smashg_torch.errors import SmashgError


@pytest.fixture(scope="module")
def builtin_models():
    """krr per gesture on the built-in generator's clips 0-3 (clip 4 of each held out)."""
    import torch

    from smashg_torch.data.synthetic import generate_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec

    torch.set_num_threads(1)
    ds = generate_dataset(n_clips=5, seed=1)
    train = [i for i, c in enumerate(ds.clips) if not c.name.endswith("4")]
    return ds, fit_models(ds, ds.labels, "krr", spec=FeatureSpec(), train_idx=train)


@pytest.mark.parametrize("kind", ["clean", "noisy"])
def test_the_decision_on_a_known_clip_comes_before_the_clip_ends(builtin_models, kind):
    ds, models = builtin_models
    clip = next(c for c in ds.clips if c.name == "call_me_004")  # held out
    kp = clip.extra["keypoints_clean"] if kind == "clean" else clip.keypoints
    rec = LiveRecogniser(models)
    updates = [rec.update(t, kp[t] if (kind == "clean" or clip.mask[t]) else None) for t in range(len(clip))]
    assert rec.decisions, "no decision"
    gesture, onset, frame = rec.decisions[0]
    assert gesture == "call_me"
    assert onset < frame < len(clip) - 1  # decided while the clip still runs
    decided = [u for u in updates if u.new_decision]
    assert len(decided) == 1 and decided[0].frame == frame and decided[0].confidence >= rec.settings.confidence
    assert all(u.best is None for u in updates[:onset])  # nothing is scored while resting


def test_a_resting_hand_starts_nothing(builtin_models):
    ds, models = builtin_models
    fist = ds.clips[0].extra["keypoints_clean"][0]
    rec = LiveRecogniser(models)
    for t in range(20):
        u = rec.update(t, fist)
    assert u.onset is None and u.best is None and not rec.decisions


def test_confidence_grows_with_consistent_evidence():
    rng = np.random.default_rng(0)
    assert confidence(np.ones(10), np.ones(10)) == 0.5
    best = rng.normal(1.0, 0.1, 20)
    assert confidence(best, best + 0.2) > 0.99
    assert confidence(best[:3], best[:3] + rng.normal(0.0, 0.3, 3)) < 0.99
    assert confidence(best[:1], best[:1] + 1) == 0.5  # one pair is no evidence


def test_bad_settings_and_models_are_refused(builtin_models, tmp_path):
    _, models = builtin_models
    with pytest.raises(SmashgError, match="window"):
        LiveSettings(window=2).check()
    with pytest.raises(SmashgError, match="confidence"):
        LiveSettings(confidence=1.0).check()
    with pytest.raises(SmashgError, match="no gesture models"):
        LiveRecogniser({})
    with pytest.raises(SmashgError, match="no such folder"):
        load_gesture_models(tmp_path / "none", "krr")
    models["ok"].save(tmp_path / "ck" / "ok" / "krr")
    with pytest.raises(SmashgError, match="1 krr model"):
        load_gesture_models(tmp_path / "ck", "krr")
    models["paper"].save(tmp_path / "ck" / "paper" / "krr")
    assert sorted(load_gesture_models(tmp_path / "ck", "krr")) == ["ok", "paper"]


def test_a_right_hand_is_mirrored_into_the_left_convention():
    from smashg_torch.pose.result import HandResult

    world = np.arange(63, dtype=float).reshape(21, 3)
    right = HandResult(np.zeros((21, 3)), world, 1.0, 0.1, (10, 10))  # 'Left' label, unmirrored view: a right hand
    left = HandResult(np.zeros((21, 3)), world, 1.0, 0.9, (10, 10))
    assert np.allclose(hand_keypoints(right)[:, 0], -world[:, 0])
    assert np.allclose(hand_keypoints(left), world)
    assert hand_keypoints(None) is None


class _ReplayEstimator:
    """A stand-in pose backend: the clip's keypoints, one per frame, slowly (as if estimating)."""

    def __init__(self, keypoints, delay=0.0):
        from smashg_torch.pose.result import HandResult

        self.results = [HandResult(np.zeros((21, 3)), k, 1.0, 0.9, (32, 32)) for k in keypoints]
        self.delay, self.k = delay, 0

    def estimate(self, frame):
        import time

        time.sleep(self.delay)
        index = int(frame[0, 0, 0]) if self.delay == 0 else self.k
        self.k += 1
        return self.results[min(index, len(self.results) - 1)]


def _video(tmp_path, n, fps=15.0):
    from support.videos import write_video

    return write_video(tmp_path / "v.avi", [np.full((32, 32, 3), k, np.uint8) for k in range(n)], fps=fps, fourcc="MJPG")


def test_run_live_over_a_video_file_decides_and_reports_latency(builtin_models, tmp_path):
    ds, models = builtin_models
    clip = next(c for c in ds.clips if c.name == "call_me_004")
    video = _video(tmp_path, len(clip))
    report = run_live(video, _ReplayEstimator(clip.extra["keypoints_clean"]), models, realtime=False)
    assert report.processed == len(clip) and report.frames_dropped == 0
    assert report.decisions and report.decisions[0][0] == "call_me"
    assert len(report.latency_ms) == len(clip) and min(report.latency_ms) >= 0


def test_run_live_in_real_time_drops_frames_when_the_estimator_is_slow(builtin_models, tmp_path):
    ds, models = builtin_models
    clip = next(c for c in ds.clips if c.name == "call_me_004")
    video = _video(tmp_path, 30, fps=150.0)  # 150 fps source, estimator 20 ms a frame
    settings = LiveSettings(model_fps=150.0)
    report = run_live(video, _ReplayEstimator(clip.extra["keypoints_clean"], delay=0.02), models, settings, realtime=True, buffer=2)
    assert report.frames_dropped > 0 and report.max_buffered <= 2
    assert report.processed + report.frames_dropped == report.frames_read == 30


def test_after_a_decision_a_still_hand_re_arms_the_recogniser(builtin_models):
    ds, models = builtin_models
    kp = next(c for c in ds.clips if c.name == "call_me_004").extra["keypoints_clean"]
    rest = LiveSettings().rest_frames
    frames = list(kp) + [kp[-1]] * (rest + 2) + list(kp)  # the gesture, a pause, the gesture again
    rec = LiveRecogniser(models)
    for t, k in enumerate(frames):
        rec.update(t, k)
    assert len(rec.decisions) == 2
    (first, onset1, at1), (_, onset2, at2) = rec.decisions
    assert first == "call_me" and at1 < len(kp)
    assert onset2 >= len(kp) and at2 > onset2  # the second gesture is found after the pause, from its own onset


def test_run_live_maps_the_keypoints_through_a_skeleton_adapter(builtin_models, tmp_path):
    from smashg_torch.pose.adapter import SkeletonAdapter, fit_adapter

    ds, models = builtin_models
    clip = next(c for c in ds.clips if c.name == "call_me_004")
    clean = clip.extra["keypoints_clean"]
    W = SkeletonAdapter.identity().weights.copy()
    W[:63] *= 1.4  # another skeleton: a bigger hand, fingertips pushed off the palm
    W[63, [3 * j + 1 for j in (4, 8, 12, 16, 20)]] = 0.012
    other = SkeletonAdapter(W, "joint-affine").apply(clean)
    adapter = fit_adapter(other, clean, "joint-affine", ridge=0.0)
    assert np.allclose(adapter.apply(other), clean, atol=1e-9)
    video = _video(tmp_path, len(clip))
    plain = run_live(video, _ReplayEstimator(other), models, realtime=False)
    mapped = run_live(video, _ReplayEstimator(other), models, realtime=False, adapter=adapter)
    assert mapped.decisions and mapped.decisions[0][0] == "call_me"
    assert [d[0] for d in plain.decisions] != [d[0] for d in mapped.decisions]


def _stretch(kp: np.ndarray, factor: int) -> np.ndarray:
    """The clip ``factor`` times slower: linear interpolation between its frames."""
    t = np.linspace(0, len(kp) - 1, factor * (len(kp) - 1) + 1)
    i = np.minimum(np.floor(t).astype(int), len(kp) - 2)
    w = (t - i)[:, None, None]
    return (1 - w) * kp[i] + w * kp[i + 1]


@pytest.mark.parametrize("slow", [1, 4])
def test_the_onset_is_a_distance_from_rest_so_smooth_and_slow_gestures_reach_it(builtin_models, slow):
    """Noise-free keypoints (as a smoothing estimator gives) and a gesture 4x slower than any
    built-in clip still reach the onset: the distance is to the resting pose, not to the last
    few frames (a 2-frame speed test that a smooth or slow hand never passes)."""
    ds, models = builtin_models
    held = [c for c in ds.clips if c.name.endswith("4")]
    assert len(held) == 6
    for clip in held:
        kp = _stretch(clip.extra["keypoints_clean"], slow)
        rec = LiveRecogniser(models)
        updates = [rec.update(t, kp[t]) for t in range(len(kp))]
        assert rec.onset is not None or rec.decisions, f"{clip.name} x{slow}: never left the resting pose"
        onset = rec.decisions[0][1] if rec.decisions else rec.onset
        # the onset is where the hand is first onset_mm from its start, not long after
        dist = np.array([u.moved_mm for u in updates[:onset + 1]])
        assert dist[onset] > rec.settings.onset_mm and onset < 0.8 * len(kp), clip.name


def test_a_still_noisy_hand_and_a_slowly_drifting_rest_start_nothing(builtin_models):
    ds, models = builtin_models
    fist = ds.clips[0].extra["keypoints_clean"][0]
    rng = np.random.default_rng(3)
    rec = LiveRecogniser(models)
    centre = fist.mean(axis=0)
    for t in range(300):  # jitter of 3 mm per joint; the hand wanders 0.5 m and turns 40 degrees
        a = np.deg2rad(40.0 * t / 300)
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        kp = (fist - centre) @ turn.T + centre + rng.normal(0, 0.003, fist.shape) + np.array([0.5 * t / 300, 0.0, 0.0])
        u = rec.update(t, kp)
    assert u.onset is None and not rec.decisions


def test_the_default_models_are_scored_by_their_likelihood():
    """With the shipped eflow models (every one has a likelihood) the window's scores are each
    model's mean -log p(z[t+h] | z[t]) with the covariances shared as the batch recogniser
    shares them, and a camera clip is decided as its gesture."""
    from smashg_torch.analysis.recognition import likelihood_terms, shared_likelihoods
    from smashg_torch.data.camera import open_camera_data
    from smashg_torch.dynamics.shipped import SHIPPED_DIR

    models = load_gesture_models(SHIPPED_DIR)
    rec = LiveRecogniser(models)
    assert rec.method == "likelihood"
    shared = shared_likelihoods(models)
    clip = next(c for c in open_camera_data().clips if c.name == "ok_004")
    checked = 0
    for t in range(len(clip)):
        u = rec.update(t, clip.keypoints[t] if clip.mask[t] else None)
        if u.scores and rec.onset is not None:
            window = rec._window_clip()
            for g, m in shared.items():
                assert u.scores[g] == pytest.approx(float(np.nanmean(-likelihood_terms(m, window))))
            checked += 1
    assert checked >= 5
    assert [d[0] for d in rec.decisions][:1] == ["ok"]
