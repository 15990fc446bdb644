import numpy as np
import pytest
import torch
from conftest import random_hand

from smashg_torch import features as F
from smashg_torch.layout import BONES

SPECS = [F.FeatureSpec(), F.FeatureSpec("6d"), F.FeatureSpec("euler", True), F.FeatureSpec("6d", True)]


def random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_round_trip_float64(spec, rng):
    k = random_hand(rng, (7, 11)) + rng.normal(size=(7, 11, 1, 3))
    f = F.encode(k, spec)
    assert f.shape == (7, 11, spec.dim)
    back = F.decode(f, spec, root=None if spec.include_root else k[..., 0, :])
    assert np.abs(back - k).max() < 1e-9


def test_torch_matches_numpy_and_has_gradients(rng):
    k = random_hand(rng, (4,))
    spec = F.FeatureSpec("6d", True)
    kt = torch.tensor(k, requires_grad=True)
    ft = F.encode(kt, spec)
    assert isinstance(ft, torch.Tensor)
    np.testing.assert_allclose(ft.detach().numpy(), F.encode(k, spec), atol=1e-12)
    ft.pow(2).sum().backward()
    assert kt.grad is not None and torch.isfinite(kt.grad).all() and kt.grad.abs().sum() > 0


@pytest.mark.parametrize("spec", [F.FeatureSpec(), F.FeatureSpec("6d")], ids=str)
def test_invariant_to_rotation_and_translation_of_the_hand(spec, rng):
    k = random_hand(rng, (5,))
    Rg, t = random_rotation(rng), rng.normal(size=3)
    moved = k @ Rg.T + t
    f0, f1 = F.encode(k, spec), F.encode(moved, spec)
    r = spec.rot_dim
    # the finger features do not change at all ...
    np.testing.assert_allclose(f1[:, r:], f0[:, r:], atol=1e-10)
    # ... and the orientation changes by exactly the applied rotation
    O0 = F.palm_frame(k).transpose(0, 2, 1)
    O1 = F.palm_frame(moved).transpose(0, 2, 1)
    np.testing.assert_allclose(O1, Rg @ O0, atol=1e-10)


def test_bone_vector_lengths_equal_bone_lengths(rng):
    k = random_hand(rng, (6,))
    f = F.encode(k, F.FeatureSpec())
    bones = f[:, 3:].reshape(6, 20, 3)
    lengths = np.stack([np.linalg.norm(k[:, c] - k[:, p], axis=-1) for p, c in BONES], axis=1)
    np.testing.assert_allclose(np.linalg.norm(bones, axis=-1), lengths, atol=1e-12)


def test_palm_frame_convention_on_a_left_hand():
    # left hand, palm to the camera (camera looks along +z), fingers up (-y), thumb at image left (-x)
    k = np.zeros((21, 3))
    k[5] = [-0.02, -0.08, 0.0]  # index knuckle
    k[17] = [0.03, -0.065, 0.0]  # pinky knuckle
    k[1] = [-0.03, -0.03, -0.01]
    R = F.palm_frame(k)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    p = (k - k[0]) @ R.T
    assert p[5, 0] > 0 and abs(p[5, 1]) < 1e-12 and abs(p[5, 2]) < 1e-12  # index knuckle on +x
    assert abs(p[17, 1]) < 1e-12  # pinky knuckle in the x-z plane
    # +y (= u x v) points away from the camera: out of the back of a left hand facing it
    assert R[1, 2] > 0.99
    assert p[1, 2] > 0  # +z toward the thumb side


def test_euler_round_trip_away_from_gimbal_lock(rng):
    ang = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(100, 3))
    M = F.euler_to_matrix(torch.as_tensor(ang))
    back = F.matrix_to_euler(M).numpy()
    np.testing.assert_allclose(back, ang, atol=1e-10)
    # the documented order: Ry(yaw) Rx(tilt) Rz(roll), rotations about camera axes
    def axis_rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r
    roll, tilt, yaw = ang[0]
    np.testing.assert_allclose(M[0].numpy(), axis_rot(1, yaw) @ axis_rot(0, tilt) @ axis_rot(2, roll), atol=1e-12)


def test_reference_pose_has_zero_angles_and_roll_is_in_image_plane():
    k = np.zeros((21, 3))
    k[5] = [0.0, -0.08, 0.0]  # index knuckle straight up
    k[17] = [0.05, -0.07, 0.0]
    np.testing.assert_allclose(F.encode(k)[:3], 0.0, atol=1e-12)
    c, s = np.cos(0.5), np.sin(0.5)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # a turn in the image plane
    np.testing.assert_allclose(F.encode(k @ Rz.T)[:3], [0.5, 0.0, 0.0], atol=1e-12)


def test_degenerate_palm_is_rejected():
    k = np.zeros((21, 3))
    k[5] = [0, -0.08, 0]
    k[17] = [0, -0.06, 0]  # collinear with the index knuckle and the wrist
    with pytest.raises(ValueError, match="degenerate palm"):
        F.encode(k)


def test_decode_rejects_wrong_width():
    with pytest.raises(ValueError, match="expected 63"):
        F.decode(np.zeros((2, 60)))


def test_unknown_rotation():
    with pytest.raises(ValueError, match="unknown rotation"):
        F.FeatureSpec("quaternion")


@pytest.mark.parametrize("gesture", ["thumbs_up", "call_me", "lets_drink", "paper"])
def test_inverts_the_generators_ground_truth(gesture):
    from smashg_torch.data.synthetic import make_clip

    clip = make_clip(gesture, np.random.default_rng(3))
    clean = clip.extra["keypoints_clean"]
    f = F.encode(clean)
    # exact inverse on the generator's own hands
    assert np.abs(F.decode(f, root=clean[:, 0]) - clean).max() < 1e-6
    # the orientation features recover the rotation the generator applied (up to its drift):
    # roll in the image plane, yaw about the vertical
    turn = np.rad2deg(f[-1, :3] - f[0, :3])
    assert abs(turn[0] - clip.provenance["roll_deg"]) < 8
    assert abs(turn[2] - clip.provenance["yaw_deg"]) < 8


@pytest.mark.parametrize("knuckle,name", [(5, "wrist->index-knuckle"), (17, "wrist->pinky-knuckle")])
@pytest.mark.parametrize("offset", [0.0, 1e-10])
@pytest.mark.parametrize("fn", [F.palm_frame, F.encode], ids=["palm_frame", "encode"])
def test_knuckle_on_the_wrist_is_a_clear_error_not_nan(rng, knuckle, name, offset, fn):
    k = random_hand(rng, (5,))
    k[[1, 3], knuckle] = k[[1, 3], 0] + offset  # within 1e-9 m of the wrist in frames 1 and 3
    with pytest.raises(ValueError, match=rf"zero-length {name} .*frames? \[1, 3\]"):
        fn(k)
    with pytest.raises(ValueError, match=rf"zero-length {name}"):
        fn(torch.tensor(k))  # torch input too
    with pytest.raises(ValueError, match=rf"zero-length {name}"):
        fn(k[1])  # a single frame


def test_both_knuckles_on_the_wrist_names_both(rng):
    k = random_hand(rng, (4,))
    k[0, 5] = k[0, 0]
    k[2, 17] = k[2, 0]
    with pytest.raises(ValueError) as err:
        F.encode(k)
    msg = str(err.value)
    assert "wrist->index-knuckle at frame [0]" in msg and "wrist->pinky-knuckle at frame [2]" in msg


def test_a_short_but_real_palm_still_encodes(rng):
    # knuckles 1e-6 m from the wrist (a tiny hand) are fine: only ~1e-9 m counts as zero
    k = random_hand(rng, (3,)) * 1e-5
    f = F.encode(k)
    assert np.isfinite(f).all()
    assert np.abs(F.decode(f, root=k[:, 0]) - k).max() < 1e-12


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("fn", [F.palm_frame, F.encode], ids=["palm_frame", "encode"])
def test_non_finite_keypoints_are_rejected(rng, bad, fn):
    k = random_hand(rng, (2, 4))
    k[1, 2, 8, 0] = bad  # a fingertip only: the palm is fine but the features would be NaN
    with pytest.raises(ValueError, match=r"non-finite keypoints at frame \[\(1, 2\)\]"):
        fn(k)


def test_clip_states_still_gives_nan_rows_for_dropped_frames():
    from smashg_torch.data.synthetic import make_clip
    from smashg_torch.features import clip_states

    clip = make_clip("ok", np.random.default_rng(0))
    clip.mask[[2, 5]] = False
    clip.keypoints[[2, 5]] = np.nan  # dropped frames are stored as NaN
    clip.validate()
    s = clip_states(clip, F.FeatureSpec())
    assert np.isnan(s[[2, 5]]).all()
    assert np.isfinite(s[clip.mask]).all()
    np.testing.assert_allclose(s[clip.mask], F.encode(clip.keypoints[clip.mask]), atol=0)


def test_the_studys_unturned_fist_is_rolled_not_at_zero():
    # the docstring's claim: the reference puts wrist->index-knuckle straight up, which an
    # upright fist does not, so the generator's unturned fist has about -17 deg of roll
    from smashg_torch.data.synthetic import HandShape, fist_pose, pose_keypoints

    shape = HandShape.default()
    roll, tilt, yaw = np.rad2deg(F.encode(pose_keypoints(fist_pose(shape), shape))[:3])
    assert -20 < roll < -14 and abs(tilt) < 5 and abs(yaw) < 5
