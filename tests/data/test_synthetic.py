"""Tests of the synthetic gesture generator (smashg_torch.data.synthetic)."""
from __future__ import annotations

import numpy as np
import pytest

from smashg_torch import GESTURES
from smashg_torch.data import load_dataset
from smashg_torch.data.synthetic import (
    ANGLE_LIMITS,
    ANGLE_NAMES,
    GESTURE_NAMES,
    HandPose,
    HandShape,
    fist_pose,
    generate_dataset,
    gesture_target,
    make_clip,
    palm_normal,
    pose_keypoints,
    write_builtin_dataset,
)
from smashg_torch.errors import DatasetError
from smashg_torch.layout import BONES, FINGER_KEYPOINTS, FINGERS

LONG = ("index", "middle", "ring", "pinky")


@pytest.fixture(scope="module")
def dataset():
    return generate_dataset(n_clips=9, seed=0)


# --- geometry helpers on (21, 3) keypoints --------------------------------------------------


def chain_ratio(kp: np.ndarray, finger: str) -> float:
    """Straightness of a finger: base-to-tip distance over the summed bone lengths from the
    base (MCP for the long fingers, the thumb's MCP for the thumb). 1 = straight."""
    k = FINGER_KEYPOINTS[finger]
    chain = k[1:] if finger == "thumb" else k
    bones = np.linalg.norm(np.diff(kp[list(chain)], axis=0), axis=1).sum()
    return float(np.linalg.norm(kp[chain[-1]] - kp[chain[0]]) / bones)


def extended(kp, finger) -> bool:
    return chain_ratio(kp, finger) > 0.85


def curled(kp, finger) -> bool:
    return chain_ratio(kp, finger) < 0.6


def finger_length(kp, finger) -> float:
    """Wrist to tip along the bones."""
    k = (0,) + FINGER_KEYPOINTS[finger]
    return float(np.linalg.norm(np.diff(kp[list(k)], axis=0), axis=1).sum())


def unit(v):
    return v / np.linalg.norm(v)


def last_clean(clip) -> np.ndarray:
    return clip.extra["keypoints_clean"][-1]


# --- determinism ------------------------------------------------------------------------------


def test_same_seed_same_data_different_seed_different():
    a = generate_dataset(n_clips=2, seed=5)
    b = generate_dataset(n_clips=2, seed=5)
    c = generate_dataset(n_clips=2, seed=6)
    assert [x.name for x in a.clips] == [x.name for x in b.clips]
    for x, y in zip(a.clips, b.clips):
        assert np.array_equal(x.keypoints, y.keypoints, equal_nan=True)
        assert np.array_equal(x.mask, y.mask)
        assert np.array_equal(x.extra["keypoints_clean"], y.extra["keypoints_clean"])
        assert x.provenance == y.provenance
    for x, z in zip(a.clips, c.clips):
        if x.keypoints.shape == z.keypoints.shape:
            assert not np.allclose(x.extra["keypoints_clean"], z.extra["keypoints_clean"])
    # a clip does not depend on which other clips are generated
    d = generate_dataset(n_clips=1, seed=5, gestures=("ok",))
    assert np.array_equal(d.clips[0].keypoints, a.by_label("ok")[0].keypoints, equal_nan=True)
    x = make_clip("paper", np.random.default_rng(1))
    y = make_clip("paper", np.random.default_rng(1))
    assert np.array_equal(x.keypoints, y.keypoints, equal_nan=True)


# --- start and end poses ----------------------------------------------------------------------


def test_every_clip_starts_in_a_fist_palm_to_camera(dataset):
    for clip in dataset.clips:
        kp = clip.extra["keypoints_clean"][0]
        for finger in LONG:
            tip = FINGER_KEYPOINTS[finger][-1]
            assert np.linalg.norm(kp[tip] - kp[0]) < 0.45 * finger_length(kp, finger), (clip.name, finger)
            assert curled(kp, finger), (clip.name, finger)
        # the thumb lies across the front of the index/middle fingers' middle phalanges
        middles = 0.5 * (kp[[6, 10]] + kp[[7, 11]]).mean(axis=0)
        normal = palm_normal(kp)
        assert np.linalg.norm(kp[4] - middles) < 0.04, clip.name
        assert np.dot(kp[3] - kp[6], normal) > 0.005, f"{clip.name}: thumb IP not in front of the index"
        assert normal[2] < -0.85, f"{clip.name}: palm not toward the camera ({normal})"


def _check_end(gesture: str, kp: np.ndarray, name: str) -> None:
    normal = palm_normal(kp)
    if gesture == "paper":
        for finger in FINGERS:
            assert extended(kp, finger), (name, finger, chain_ratio(kp, finger))
        assert normal[2] < -0.8, name
        # slightly spread: the fingertips are further apart than the knuckles
        assert np.linalg.norm(kp[8] - kp[20]) > np.linalg.norm(kp[5] - kp[17]), name
    elif gesture == "scissors":
        for finger in ("index", "middle"):
            assert extended(kp, finger), (name, finger)
        for finger in ("ring", "pinky"):
            assert curled(kp, finger), (name, finger)
        spread = np.degrees(np.arccos(np.dot(unit(kp[8] - kp[5]), unit(kp[12] - kp[9]))))
        assert spread > 15, f"{name}: index and middle not in a V ({spread:.1f} deg)"
        ring_pinky = 0.25 * (kp[14] + kp[15] + kp[18] + kp[19])
        assert np.linalg.norm(kp[4] - ring_pinky) < 0.035, f"{name}: thumb not over ring/pinky"
        assert not extended(kp, "thumb") or np.linalg.norm(kp[4] - ring_pinky) < 0.035
        assert normal[2] < -0.8, name
    elif gesture == "thumbs_up":
        assert extended(kp, "thumb"), name
        assert -unit(kp[4] - kp[2])[1] > 0.7, f"{name}: thumb does not point up"
        for finger in LONG:
            assert curled(kp, finger), (name, finger)
    elif gesture == "ok":
        assert np.linalg.norm(kp[4] - kp[8]) < 0.015, f"{name}: thumb and index tips apart"
        for finger in ("middle", "ring", "pinky"):
            assert extended(kp, finger), (name, finger)
        assert chain_ratio(kp, "index") < 0.8, f"{name}: index not curled around"
        assert normal[2] < -0.8, name
    elif gesture == "call_me":
        for finger in ("thumb", "pinky"):
            assert extended(kp, finger), (name, finger)
        for finger in ("index", "middle", "ring"):
            assert curled(kp, finger), (name, finger)
        assert normal[2] > 0.3, f"{name}: palm not turned away ({normal})"
        assert kp[4, 1] < kp[20, 1], f"{name}: thumb tip not above the pinky tip"
    elif gesture == "lets_drink":
        for finger in ("thumb", "pinky"):
            assert extended(kp, finger), (name, finger)
        for finger in ("index", "middle", "ring"):
            assert curled(kp, finger), (name, finger)
        assert normal[2] < -0.7, f"{name}: palm not toward the camera ({normal})"
        assert kp[20, 1] < kp[4, 1], f"{name}: pinky tip not above the thumb tip"
    else:  # pragma: no cover
        raise AssertionError(gesture)


@pytest.mark.parametrize("gesture", GESTURES)
def test_each_gesture_ends_in_its_pose(dataset, gesture):
    clips = dataset.by_label(gesture)
    assert len(clips) == 9
    for clip in clips:
        _check_end(gesture, last_clean(clip), clip.name)


@pytest.mark.parametrize("gesture", GESTURES)
def test_end_pose_checks_tell_gestures_apart(dataset, gesture):
    """The pose checks are not vacuous: each gesture's end pose fails every other gesture's check."""
    kp = last_clean(dataset.by_label(gesture)[0])
    for other in GESTURES:
        if other != gesture:
            with pytest.raises(AssertionError):
                _check_end(other, kp, gesture)


def test_gesture_targets_in_the_hand_frame():
    shape = HandShape.default()
    fist = pose_keypoints(fist_pose(shape), shape)
    for finger in FINGERS:
        assert chain_ratio(fist, finger) < 0.9  # even the thumb is bent in a fist
    ok = pose_keypoints(gesture_target("ok", shape), shape)
    assert np.linalg.norm(ok[4] - ok[8]) < 0.01
    for g in GESTURES:
        assert gesture_target(g, shape).angles.shape == (len(ANGLE_NAMES),)
    with pytest.raises(ValueError):
        gesture_target("rock", shape)


# --- kinematics -------------------------------------------------------------------------------


def test_bones_are_rigid_and_anatomical(dataset):
    for clip in dataset.clips:
        kp = clip.extra["keypoints_clean"]
        assert np.isfinite(kp).all()
        lengths = np.stack([np.linalg.norm(kp[:, c] - kp[:, p], axis=-1) for p, c in BONES], axis=1)
        assert np.ptp(lengths, axis=0).max() < 1e-9, clip.name
        # middle finger (wrist to tip) of an adult hand: ~0.175 m, scaled by ~N(1, 0.07)
        middle = finger_length(kp[0], "middle")
        assert 0.13 < middle < 0.23, (clip.name, middle)
        assert abs(middle / 0.175 - clip.provenance["hand_scale"]) < 0.1, clip.name


def test_default_shape_and_sampling():
    shape = HandShape.default()
    assert np.allclose(shape.phalanges[0], [0.040, 0.023, 0.020])
    assert np.allclose(np.linalg.norm(shape.mcp, axis=1), [0.080, 0.080, 0.075, 0.070], atol=2e-4)
    assert 0.045 < np.linalg.norm(shape.mcp[0] - shape.mcp[3]) < 0.065
    rng = np.random.default_rng(0)
    scales = np.array([HandShape.sample(rng).scale for _ in range(300)])
    assert abs(scales.mean() - 1) < 0.02 and 0.055 < scales.std() < 0.085
    rng = np.random.default_rng(0)
    assert np.std([HandShape.sample(rng, scale_sd=0.01).scale for _ in range(100)]) < 0.02


def _bend_deg(kp, a, b, c) -> np.ndarray:
    """The bend (deg) between bones a->b and b->c, over frames."""
    u = kp[:, b] - kp[:, a]
    v = kp[:, c] - kp[:, b]
    cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_joint_angles_within_human_limits(dataset):
    tol = 1e-9
    for clip in dataset.clips:
        angles = clip.extra["joint_angles"]
        assert angles.shape == (len(clip), len(ANGLE_NAMES))
        assert (angles >= ANGLE_LIMITS[:, 0] - tol).all() and (angles <= ANGLE_LIMITS[:, 1] + tol).all(), clip.name
        # independently, from the clean keypoints: PIP <= 110, DIP <= 80, thumb MCP <= 60, IP <= 80
        kp = clip.extra["keypoints_clean"]
        for finger in LONG:
            m, p, d, t = FINGER_KEYPOINTS[finger]
            assert _bend_deg(kp, m, p, d).max() < 110 + 1e-6, (clip.name, finger)
            assert _bend_deg(kp, p, d, t).max() < 80 + 1e-6, (clip.name, finger)
            # MCP flexion 0..90 deg: the proximal phalanx never points out of the back of the hand
            normal = palm_normal(kp)
            prox = (kp[:, p] - kp[:, m]) / np.linalg.norm(kp[:, p] - kp[:, m], axis=-1, keepdims=True)
            assert ((prox * normal).sum(-1) > -np.sin(np.radians(12))).all(), (clip.name, finger)
        assert _bend_deg(kp, 1, 2, 3).max() < 60 + 1e-6, clip.name
        assert _bend_deg(kp, 2, 3, 4).max() < 80 + 1e-6, clip.name


def test_pose_keypoints_api_and_clamping():
    shape = HandShape.default()
    rng = np.random.default_rng(2)
    angles = rng.uniform(-3, 3, size=(7, len(ANGLE_NAMES)))
    kp = pose_keypoints(HandPose(angles), shape)
    assert kp.shape == (7, 21, 3)
    assert np.allclose(kp[:, 0], 0)
    clamped = np.clip(angles, ANGLE_LIMITS[:, 0], ANGLE_LIMITS[:, 1])
    assert np.allclose(kp, pose_keypoints(HandPose(clamped), shape))
    as_dict = {name: angles[:, i] for i, name in enumerate(ANGLE_NAMES)}
    assert np.allclose(kp, pose_keypoints(as_dict, shape))
    # a zero pose: straight fingers pointing up the image (-y), thumb side on the image left (-x)
    flat = pose_keypoints({}, shape)
    assert (flat[[8, 12, 16, 20], 1] < flat[[5, 9, 13, 17], 1] - 0.05).all()
    assert flat[5, 0] < flat[9, 0] < flat[13, 0] < flat[17, 0]
    paper = pose_keypoints(gesture_target("paper", shape), shape)
    assert paper[4, 0] < paper[[8, 12, 16, 20], 0].min()
    assert palm_normal(flat)[2] < -0.9
    with pytest.raises(ValueError):
        pose_keypoints({"index_knuckle": np.zeros(3)}, shape)


# --- clip statistics --------------------------------------------------------------------------


def test_noise_and_dropped_frames(dataset):
    dropped = total = 0
    for clip in dataset.clips:
        mask = clip.mask
        assert mask[0] and mask[-1], clip.name
        assert np.isnan(clip.keypoints[~mask]).all() and np.isfinite(clip.keypoints[mask]).all()
        diff = (clip.keypoints - clip.extra["keypoints_clean"])[mask].reshape(-1, 3)
        sd = diff.std(axis=0)
        assert (0.0015 < sd[:2]).all() and (sd[:2] < 0.0035).all(), (clip.name, sd)
        assert 0.0035 < sd[2] < 0.0065, (clip.name, sd)
        # unbiased: the mean error is within 5 standard errors of 0
        assert (np.abs(diff.mean(axis=0)) < 5 * sd / np.sqrt(len(diff))).all(), clip.name
        dropped += int((~mask).sum())
        total += len(clip)
    assert 0.005 < dropped / total < 0.07, dropped / total


def test_timing_holds_and_monotone_motion(dataset):
    for clip in dataset.clips:
        p = clip.provenance
        assert clip.fps == 15.0 and clip.handedness == "left" and clip.label == p["gesture"]
        assert clip.name.startswith(clip.label + "_")
        assert p["generator"] == "smashg_torch.data.synthetic" and isinstance(p["seed"], int)
        assert 2 <= p["hold_start_frames"] <= 5 and 2 <= p["hold_end_frames"] <= 5
        assert len(clip) == p["hold_start_frames"] + p["motion_frames"] + p["hold_end_frames"]
        assert 1.0 - 0.5 / 15 <= p["motion_s"] <= 3.0 + 0.5 / 15, p["motion_s"]
        assert 0.85 <= min(p["amplitude"].values()) and max(p["amplitude"].values()) <= 1.05
        a = clip.extra["joint_angles"]
        h0, h1 = p["hold_start_frames"], p["hold_end_frames"]
        assert np.allclose(a[:h0], a[0]) and np.allclose(a[-h1:], a[-1]), clip.name
        # every angle moves monotonically from the fist to the final pose
        step = np.diff(a, axis=0)
        moving = np.abs(a[-1] - a[0]) > 1e-6
        assert moving.any()
        direction = np.sign(a[-1] - a[0])[moving]
        assert (step[:, moving] * direction >= -1e-12).all(), clip.name
        # the clean motion is smooth: no keypoint jumps by more than 6 cm between frames
        kp = clip.extra["keypoints_clean"]
        assert np.linalg.norm(np.diff(kp, axis=0), axis=-1).max() < 0.06, clip.name
        # placed ~0.4-0.6 m in front of the camera, near the optical axis
        centre = kp[:, [0, 5, 9, 13, 17]].mean(axis=1)
        assert (0.35 < centre[:, 2]).all() and (centre[:, 2] < 0.65).all(), clip.name
        assert np.abs(centre[:, :2]).max() < 0.13, clip.name
        assert clip.keypoints.dtype == np.float64


def test_motion_varies_between_clips(dataset):
    clips = dataset.by_label("paper")
    assert len({len(c) for c in clips}) > 2
    assert len({round(c.provenance["hand_scale"], 4) for c in clips}) == len(clips)


# --- i/o --------------------------------------------------------------------------------------


def test_round_trip_through_save_and_load(tmp_path):
    root = write_builtin_dataset(tmp_path / "builtin", n_clips=2, seed=1)
    loaded = load_dataset(root)
    original = generate_dataset(n_clips=2, seed=1)
    assert loaded.labels == list(GESTURE_NAMES)
    assert [c.name for c in loaded.clips] == [c.name for c in original.clips]
    for a, b in zip(loaded.clips, original.clips):
        assert a.label == b.label and a.handedness == "left" and a.fps == b.fps
        assert np.array_equal(a.keypoints, b.keypoints, equal_nan=True)
        assert np.array_equal(a.mask, b.mask)
        assert np.array_equal(a.extra["keypoints_clean"], b.extra["keypoints_clean"])
        assert a.provenance == b.provenance
    with pytest.raises(DatasetError):
        write_builtin_dataset(root, n_clips=1)
    write_builtin_dataset(root, n_clips=1, overwrite=True)
    assert len(load_dataset(root).clips) == len(GESTURE_NAMES)


def test_unknown_gesture_is_rejected():
    with pytest.raises(ValueError):
        make_clip("rock", np.random.default_rng(0))
    with pytest.raises(ValueError):
        generate_dataset(n_clips=1, gestures=("paper", "rock"))
