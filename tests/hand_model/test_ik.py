"""Batched IK: stage-1 alignment, recovery of poses made by the model itself, limits, masked
and degenerate frames, and the POSES file (the command line: tests/commands/test_ik_command.py)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from smashg_torch.data.dataset import Clip, save_clip
from smashg_torch.hand_model import limit_violation, load_hand_model, pose_to_angles
from smashg_torch.hand_model.anatomy import sample_angles
from smashg_torch.hand_model.ik import IKError, IKSettings, fit_keypoints, similarity_align
from smashg_torch.hand_model.poses import load_poses, poses_to_mesh, save_poses

sys.path.insert(0, str(Path(__file__).parent))
from test_hand_models import write_fake_mano  # noqa: E402


@pytest.fixture(scope="module")
def hand():
    return load_hand_model("builtin")


def make_sequence(model, T, rng, every=10, margin=0.0, betas=None):
    """A smooth sequence of known poses (eased between random in-limit keyframes) and its
    keypoints (of a hand of shape ``betas``, default the mean shape)."""
    keys = np.arange(0, T + every, every)
    key_angles = sample_angles(model.limits.double().numpy(), len(keys), rng, margin=margin)
    u = np.arange(T) / every
    i = np.minimum(u.astype(int), len(keys) - 2)
    w = 0.5 - 0.5 * np.cos(np.pi * (u - i))
    angles = (1 - w)[:, None, None] * key_angles[i] + w[:, None, None] * key_angles[i + 1]
    F = model.joint_frames.double().numpy()
    hand_pose = np.einsum("jak,tja->tjk", F[1:], angles[:, 1:]).reshape(T, 45)
    go = Slerp(keys, Rotation.from_rotvec(rng.normal(0, 0.6, (len(keys), 3))))(np.arange(T)).as_rotvec()
    scale = rng.uniform(0.9, 1.1, T)
    transl = np.c_[rng.normal(0, 0.03, (T, 2)), rng.uniform(0.4, 0.6, T)]
    b = None if betas is None else torch.as_tensor(np.asarray(betas, dtype=np.float64))[None].expand(T, -1)
    with torch.no_grad():
        _, kp = model(go, hand_pose, b, scale, transl)
    return {"global_orient": go, "hand_pose": hand_pose, "angles": angles, "keypoints": kp.double().numpy()}


def angle_errors_deg(a, b):
    ra, rb = Rotation.from_rotvec(a.reshape(-1, 3)), Rotation.from_rotvec(b.reshape(-1, 3))
    return np.rad2deg((ra.inv() * rb).magnitude())


def anatomical(model, hand_pose):
    pose = torch.as_tensor(hand_pose.reshape(-1, 15, 3), dtype=torch.float64)
    return pose_to_angles(pose, model.joint_frames.double()[1:])


def test_similarity_align_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    src = torch.as_tensor(rng.normal(0, 0.05, (5, 3)))
    R = torch.as_tensor(Rotation.random(8, random_state=1).as_matrix())
    s = torch.as_tensor(rng.uniform(0.5, 2.0, 8))
    t = torch.as_tensor(rng.normal(0, 0.3, (8, 3)))
    dst = s[:, None, None] * torch.einsum("bij,nj->bni", R, src) + t[:, None]
    s2, R2, t2 = similarity_align(src, dst)
    assert torch.allclose(s2, s) and torch.allclose(R2, R, atol=1e-10) and torch.allclose(t2, t)


def test_ik_recovers_poses_made_by_the_model(hand):
    rng = np.random.default_rng(1)
    seq = make_sequence(hand, 80, rng)
    out = fit_keypoints(seq["keypoints"], None, hand)
    assert out["mask"].all() and out["hand_pose"].shape == (80, 45) and out["betas"].shape == (10,)
    assert np.nanmean(out["residual"]) < 1e-3 and np.nanmax(out["residual"]) < 3e-3  # metres
    err = angle_errors_deg(seq["hand_pose"], out["hand_pose"])
    assert err.mean() < 3.0 and np.median(err) < 1.0
    glob = angle_errors_deg(seq["global_orient"], out["global_orient"])
    assert glob.mean() < 1.0
    # the fitted pose reproduces the fitted keypoints through the model
    _, faces, kp = poses_to_mesh(out, hand=hand)
    assert np.abs(kp - seq["keypoints"]).max() < 0.01 and faces.shape[1] == 3
    # joint limits: every output angle inside (the solver clips, and the solution was close)
    viol = limit_violation(anatomical(hand, out["hand_pose"]), hand.limits.double()[1:])
    assert float(viol.max()) < 1e-5
    assert json.loads(out["meta"])["max_clipped_deg"] < 5.0


def test_frame_by_frame_gives_the_same_answer_as_the_batch(hand):
    seq = make_sequence(hand, 6, np.random.default_rng(2))
    settings = IKSettings(smooth_weight=0.0, fit_shape=False)
    a = fit_keypoints(seq["keypoints"], None, hand, settings=settings)
    b = fit_keypoints(seq["keypoints"], None, hand, settings=settings, batched=False)
    assert angle_errors_deg(a["hand_pose"], b["hand_pose"]).max() < 0.5
    assert np.allclose(a["residual"], b["residual"], atol=2e-4)


def test_targets_outside_the_limits_are_pulled_inside(hand):
    rng = np.random.default_rng(3)
    lim = hand.limits.double().numpy().copy()
    wide = lim.copy()
    wide[1:, 2, 1] += np.deg2rad(40)  # bend 40 degrees past every limit
    wide[1:, 2, 0] -= np.deg2rad(30)
    a = sample_angles(wide, 40, rng)
    F = hand.joint_frames.double().numpy()
    hp = np.einsum("jak,tja->tjk", F[1:], a[:, 1:]).reshape(40, 45)
    with torch.no_grad():
        _, kp = hand(np.zeros((40, 3)), hp)
    out = fit_keypoints(kp.double().numpy(), None, hand)
    viol = limit_violation(anatomical(hand, out["hand_pose"]), hand.limits.double()[1:])
    assert float(viol.max()) < 1e-5
    assert json.loads(out["meta"])["max_clipped_deg"] < 5.0  # the penalty held the solution near the limits


def test_masked_nan_and_degenerate_frames_are_interpolated(hand):
    rng = np.random.default_rng(4)
    seq = make_sequence(hand, 60, rng, every=30)
    kp = seq["keypoints"].copy()
    mask = np.ones(60, bool)
    mask[[10, 11, 40]] = False
    kp[[10, 11, 40]] = np.nan
    kp[20] = np.nan  # marked valid but NaN
    kp[30, [0, 5, 9, 13, 17]] = kp[30, 0] + np.linspace(0, 1, 5)[:, None] * np.array([0.0, -0.08, 0.0])  # collinear knuckles
    messages = []
    out = fit_keypoints(kp, mask, hand, log=messages.append)
    assert any("NaN" in m and "20" in m for m in messages)
    assert any("degenerate knuckles" in m and "30" in m for m in messages)
    left_out = [10, 11, 20, 30, 40]
    assert list(np.flatnonzero(~out["mask"])) == left_out
    assert np.isnan(out["residual"][left_out]).all() and np.isfinite(out["residual"][out["mask"]]).all()
    meta = json.loads(out["meta"])
    assert meta["degenerate_frames"] == [30] and meta["nan_frames"] == [20] and meta["masked_frames"] == [10, 11, 40]
    # interpolated anatomical angles lie between the neighbours' (linear), and near the truth of a smooth motion
    A = anatomical(hand, out["hand_pose"]).numpy()
    assert np.allclose(A[10], A[9] + (A[12] - A[9]) / 3, atol=1e-6)
    assert np.allclose(A[11], A[9] + 2 * (A[12] - A[9]) / 3, atol=1e-6)
    assert np.median(angle_errors_deg(seq["hand_pose"][left_out], out["hand_pose"][left_out])) < 5.0
    assert np.isfinite(out["global_orient"]).all() and np.isfinite(out["transl"]).all()


def test_no_valid_frame_is_an_error(hand):
    with pytest.raises(IKError, match="no valid frame"):
        fit_keypoints(np.full((5, 21, 3), np.nan), None, hand, log=lambda m: None)
    with pytest.raises(IKError, match=r"\(T, 21, 3\)"):
        fit_keypoints(np.zeros((5, 20, 3)), None, hand)


def test_ik_with_a_mano_model(tmp_path):
    write_fake_mano(tmp_path / "MANO_LEFT.pkl")
    mano = load_hand_model("mano", mano_dir=tmp_path)
    seq = make_sequence(mano, 50, np.random.default_rng(5))
    out = fit_keypoints(seq["keypoints"], None, mano)
    assert np.nanmean(out["residual"]) < 1e-3
    assert np.median(angle_errors_deg(seq["hand_pose"], out["hand_pose"])) < 1.5
    meta = json.loads(out["meta"])
    assert meta["hand_model"] == "mano" and meta["mano_dir"] == str(tmp_path.resolve())
    verts, faces, _ = poses_to_mesh(out)  # rebuilds the model from meta
    assert verts.shape == (50, 778, 3) and faces.shape == (1538, 3)


# --------------------------------------------------------------------------------------
# the POSES file
# --------------------------------------------------------------------------------------


@pytest.fixture
def clip_file(tmp_path, hand):
    seq = make_sequence(hand, 30, np.random.default_rng(6))
    mask = np.ones(30, bool)
    mask[7] = False
    kp = seq["keypoints"].copy()
    kp[7] = np.nan
    clip = Clip(name="ok_000", label="ok", mask=mask, keypoints=kp, fps=15.0, handedness="left")
    return save_clip(clip, tmp_path / "clip.npz"), clip


def test_poses_file_round_trip(tmp_path, clip_file, hand):
    _, clip = clip_file
    out = fit_keypoints(clip.keypoints, clip.mask, hand, log=lambda m: None)
    path = save_poses(tmp_path / "POSES.npz", out)
    poses = load_poses(path)
    for key in ("global_orient", "hand_pose", "betas", "scale", "transl", "residual", "mask", "target_keypoints"):
        assert np.array_equal(poses[key], out[key], equal_nan=True), key
    assert poses["meta"]["hand_model"] == "builtin" and poses["meta"]["side"] == "left"
    verts, faces, kp = poses_to_mesh(poses)
    assert verts.shape == (30, hand.num_vertices, 3) and kp.shape == (30, 21, 3) and verts.dtype == np.float32


def test_an_interrupted_poses_write_leaves_the_old_file_and_no_temporary(tmp_path, clip_file, hand, monkeypatch):
    _, clip = clip_file
    poses = fit_keypoints(clip.keypoints, clip.mask, hand, iters=2, log=lambda m: None)
    (tmp_path / "o").mkdir()
    out = tmp_path / "o" / "poses"
    out.write_bytes(b"old")

    def savez(file, **arrays):
        file.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(KeyboardInterrupt):
        save_poses(out, poses)
    assert out.read_bytes() == b"old" and [p.name for p in out.parent.iterdir()] == ["poses"]


def test_ik_recovers_shape_rotation_and_pose_of_shaped_noisy_hands(hand):
    """Hands of random shape (the built-in model's four shape coefficients that move joints, sd 2),
    keypoints with 0.5 mm noise: the fit finds the shape (with a light ridge), the global
    rotation and the pose, and each of its stages is needed -- freezing the shape fit (betas
    0: correlation 0), skipping the rotation update (mean rotation error 0.99 deg) or the pose
    refinement after the shape fit (1.03 deg) each breaks a bound (measured: 0.95, 0.80 deg)."""
    settings = IKSettings(shape_weight=1e-5)
    corr, glob, err = [], [], []
    for seed in (0, 1, 2):
        rng = np.random.default_rng(seed)
        betas = np.r_[rng.normal(0, 2.0, 4), np.zeros(6)]
        seq = make_sequence(hand, 90, rng, betas=betas)
        noisy = seq["keypoints"] + rng.normal(0, 0.0005, seq["keypoints"].shape)
        out = fit_keypoints(noisy, None, hand, settings=settings)
        fitted = np.asarray(out["betas"])[:4]
        corr.append(np.corrcoef(betas[:4], fitted)[0, 1] if np.abs(fitted).max() > 0 else 0.0)
        glob.append(angle_errors_deg(seq["global_orient"], out["global_orient"]).mean())
        _, _, kp = poses_to_mesh(out, hand=hand)
        err.append(1000 * np.linalg.norm(kp - seq["keypoints"], axis=-1).mean())  # against the clean keypoints
    assert min(corr) > 0.9, corr
    assert np.mean(glob) < 0.9, glob
    assert max(err) < 2.0, err
