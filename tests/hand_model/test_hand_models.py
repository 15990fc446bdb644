"""Hand model layer: skinning functions, the built-in mesh, and the chumpy-free MANO loader
(on a synthetic pkl with MANO's keys and shapes: the licensed file cannot be used in tests)."""
import pickle
import sys
import types
from collections import Counter

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation

from smashg_torch.data.synthetic import HandPose, HandShape, pose_keypoints
from smashg_torch.hand_model import HandModelError, load_hand_model
from smashg_torch.hand_model.anatomy import MANO_PARENTS, sample_angles
from smashg_torch.hand_model.builtin import build_mesh
from smashg_torch.hand_model.lbs import batch_rodrigues, forward_kinematics, lbs, left_jacobian
from smashg_torch.hand_model.mano import MANO, load_mano_arrays, read_mano_pkl
from smashg_torch.layout import INDEX_MCP, INDEX_TIP, MANO_TIP_VERTICES

# --------------------------------------------------------------------------------------
# a synthetic MANO file
# --------------------------------------------------------------------------------------


def _fake_chumpy():
    """A stand-in chumpy.ch.Ch class (registered only while pickling), stored as chumpy does: state {'x': array}."""
    chumpy = types.ModuleType("chumpy")
    ch = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
            self._dirty_vars = set()

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch = Ch
    chumpy.ch = ch
    return chumpy, ch


def write_fake_mano(path, seed=0, side="left", drop=(), replace=None, chumpy=True, protocol=2):
    """A MANO-like pkl: the real keys and shapes, a plausible hand (the built-in mesh resampled to
    778 vertices, fingertips at MANO's tip ids), random pose blend shapes and PCA basis."""
    rng = np.random.default_rng(seed)
    mesh = build_mesh()
    V = 778
    others = np.setdiff1d(np.arange(len(mesh["vertices"])), mesh["tip_ids"])
    pick = np.empty(V, dtype=int)
    pick[list(MANO_TIP_VERTICES)] = mesh["tip_ids"]
    rest = np.setdiff1d(np.arange(V), MANO_TIP_VERTICES)
    pick[rest] = rng.choice(others, len(rest), replace=False)
    v = mesh["vertices"][pick]
    if side == "right":
        v = v * [-1.0, 1.0, 1.0]
    J_reg = np.zeros((16, V))
    joints = mesh["joints"] * ([-1.0, 1.0, 1.0] if side == "right" else 1.0)
    for j in range(16):
        near = np.argsort(np.linalg.norm(v - joints[j], axis=1))[:6]
        J_reg[j, near] = 1.0 / 6
    shapedirs = 0.003 * rng.standard_normal((V, 3, 10))
    data = {
        "v_template": v,
        "shapedirs": shapedirs,
        "posedirs": 0.0005 * rng.standard_normal((V, 3, 135)),
        "J_regressor": scipy.sparse.csc_matrix(J_reg),
        "weights": mesh["weights"][pick],
        "kintree_table": np.array([[4294967295] + list(MANO_PARENTS[1:]), list(range(16))], dtype=np.int64),
        "f": rng.integers(0, V, size=(1538, 3)).astype(np.uint32),
        "hands_components": np.linalg.qr(rng.standard_normal((45, 45)))[0].T,
        "hands_mean": 0.1 * rng.standard_normal(45),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    for k in drop:
        data.pop(k)
    data.update(replace or {})
    if chumpy and isinstance(data.get("shapedirs"), np.ndarray):
        mods = _fake_chumpy()
        sys.modules["chumpy"], sys.modules["chumpy.ch"] = mods
        try:
            data["shapedirs"] = mods[1].Ch(data["shapedirs"])
            blob = pickle.dumps(data, protocol=protocol)
        finally:
            del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    else:
        blob = pickle.dumps(data, protocol=protocol)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(blob)
    return path, {k: (np.asarray(v.toarray()) if hasattr(v, "toarray") else v) for k, v in data.items()}, shapedirs


@pytest.fixture
def mano_dir(tmp_path):
    d = tmp_path / "mano"
    write_fake_mano(d / "MANO_LEFT.pkl", side="left")
    write_fake_mano(d / "MANO_RIGHT.pkl", side="right", seed=1)
    return d


# --------------------------------------------------------------------------------------
# pure functions
# --------------------------------------------------------------------------------------


def test_rodrigues_matches_scipy_and_is_smooth_at_zero():
    rng = np.random.default_rng(0)
    r = np.concatenate([rng.normal(0, 1.5, (50, 3)), 1e-7 * rng.normal(size=(5, 3)), np.zeros((1, 3))])
    R = batch_rodrigues(torch.as_tensor(r)).numpy()
    assert np.allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    x = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    batch_rodrigues(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert torch.autograd.gradcheck(batch_rodrigues, (torch.tensor([[0.3, -0.2, 0.5], [1e-6, 0.0, 0.0]], dtype=torch.float64, requires_grad=True),))


def test_left_jacobian_is_the_derivative_of_exp():
    rng = np.random.default_rng(1)
    w = torch.as_tensor(rng.normal(0, 1, (6, 3)))
    dw = 1e-6 * torch.as_tensor(rng.normal(size=(6, 3)))
    lhs = batch_rodrigues(w + dw)
    rhs = batch_rodrigues((left_jacobian(w) @ dw[..., None])[..., 0]) @ batch_rodrigues(w)
    assert (lhs - rhs).abs().max() < 1e-11


def _naive_fk(rot, joints, parents):
    """Reference: joint by joint, 4x4 homogeneous transforms."""
    B, J = rot.shape[:2]
    T = [None] * J
    for j in range(J):
        local = torch.eye(4, dtype=rot.dtype).repeat(B, 1, 1)
        local[:, :3, :3] = rot[:, j]
        local[:, :3, 3] = joints[:, j] - (joints[:, parents[j]] if parents[j] >= 0 else 0)
        T[j] = local if parents[j] < 0 else T[parents[j]] @ local
    T = torch.stack(T, 1)
    return T[..., :3, 3], T[..., :3, :3]


def test_forward_kinematics_matches_a_naive_chain():
    rng = np.random.default_rng(2)
    rot = batch_rodrigues(torch.as_tensor(rng.normal(0, 0.7, (3, 16, 3))))
    joints = torch.as_tensor(rng.normal(0, 0.05, (3, 16, 3)))
    posed, G, t = forward_kinematics(rot, joints, MANO_PARENTS)
    ref_p, ref_G = _naive_fk(rot, joints, MANO_PARENTS)
    assert torch.allclose(posed, ref_p, atol=1e-12) and torch.allclose(G, ref_G, atol=1e-12)
    # a point attached to joint j moves rigidly with it
    assert torch.allclose((G @ joints[..., None])[..., 0] + t, posed, atol=1e-12)


def test_lbs_gradients_are_finite_and_correct():
    rng = np.random.default_rng(3)
    V, J, L = 12, 16, 2
    v_t = torch.as_tensor(rng.normal(0, 0.05, (V, 3)))
    sd = torch.as_tensor(rng.normal(0, 0.01, (V, 3, L)))
    pd = torch.as_tensor(rng.normal(0, 0.001, (9 * (J - 1), 3 * V)))
    Jr = torch.as_tensor(rng.dirichlet(np.ones(V), J))
    W = torch.as_tensor(rng.dirichlet(np.ones(J), V))
    pose = torch.tensor(np.concatenate([rng.normal(0, 0.5, (1, 3 * J)), np.zeros((1, 3 * J))]), requires_grad=True)
    betas = torch.tensor(rng.normal(size=(2, L)), requires_grad=True)
    fn = lambda p, b: lbs(b, p, v_t, sd, pd, Jr, MANO_PARENTS, W)[0]  # noqa: E731
    assert torch.autograd.gradcheck(fn, (pose, betas), atol=1e-6)
    fn(pose, betas).square().sum().backward()
    assert torch.isfinite(pose.grad).all() and torch.isfinite(betas.grad).all()


# --------------------------------------------------------------------------------------
# the built-in hand
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def builtin():
    return load_hand_model("builtin", dtype=torch.float64)


def test_builtin_mesh_is_closed_and_consistently_wound(builtin):
    assert 800 <= builtin.num_vertices <= 1500
    edges = Counter((a, b) for f in builtin.faces for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])))
    assert all(n == 1 and edges[(b, a)] == 1 for (a, b), n in edges.items())
    v = builtin.v_template.numpy()[builtin.faces]
    assert np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() > 0  # outward
    W = builtin.lbs_weights.numpy()
    assert W.min() >= 0 and np.allclose(W.sum(1), 1)


def test_builtin_rest_pose_reproduces_template_and_generator(builtin):
    v, k = builtin(torch.zeros(1, 3), torch.zeros(1, 45))
    assert torch.allclose(v[0], builtin.v_template, atol=1e-12)
    gen = pose_keypoints(HandPose(np.zeros(21)), HandShape.default())
    assert np.allclose(k[0, 5:].numpy(), gen[5:], atol=1e-9)  # the four fingers are the generator's
    assert np.allclose(k[0, 0].numpy(), 0.0) and np.allclose(k[0, 1].numpy(), gen[1])
    # camera convention of a left hand: fingers up (-y), thumb toward -x, palm normal toward the camera (-z)
    assert k[0, 12, 1] < -0.15 and k[0, 4, 0] < -0.08
    normal = np.cross(k[0, 17] - k[0, 0], k[0, 5] - k[0, 0])
    assert normal[2] < 0


def test_index_mcp_bend_of_90_degrees_points_the_finger_at_the_palm_side(builtin):
    F = builtin.joint_frames
    pose = torch.zeros(1, 15, 3, dtype=torch.float64)
    pose[0, 0] = F[1].T @ torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64)  # joint 1 = index MCP, bend axis
    _, k = builtin(torch.zeros(1, 3), pose.reshape(1, 45))
    rest = builtin.rest_keypoints()[0]
    mcp, tip = rest[INDEX_MCP], rest[INDEX_TIP]
    t = (tip - mcp) / torch.linalg.norm(tip - mcp)
    P = torch.linalg.cross(rest[17] - rest[0], rest[5] - rest[0])  # out of the palm: toward the camera (-z)
    P = P / torch.linalg.norm(P)
    assert P[2] < -0.99
    expected = mcp + torch.linalg.norm(tip - mcp) * (P - (P @ t) * t) / torch.linalg.norm(P - (P @ t) * t)
    assert torch.allclose(k[0, INDEX_TIP], expected, atol=1e-9)
    assert torch.allclose(k[0, :INDEX_MCP + 1], rest[:INDEX_MCP + 1], atol=1e-12)  # the thumb and the knuckle stay


def test_builtin_shape_scale_transl_and_right_side(builtin):
    rest = builtin.rest_keypoints()[0]
    longer = builtin.rest_keypoints(torch.tensor([[1.0] + [0.0] * 9], dtype=torch.float64))[0]
    seg = lambda k: torch.linalg.norm(k[8] - k[5])  # noqa: E731  index MCP -> tip
    assert torch.isclose(seg(longer), 1.05 * seg(rest), rtol=1e-6)
    _, k = builtin(torch.zeros(2, 3), torch.zeros(2, 45), None, torch.tensor([1.0, 2.0]), torch.tensor([[0, 0, 0.5]] * 2))
    assert torch.allclose(k[1] - k[1, :1], 2 * (k[0] - k[0, :1])) and torch.allclose(k[:, 0], torch.tensor([[0, 0, 0.5]] * 2, dtype=torch.float64))
    right = load_hand_model("builtin", side="right", dtype=torch.float64)
    assert right.side == "right"
    assert torch.allclose(right.rest_keypoints()[0], rest * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    v = right.v_template.numpy()[right.faces]
    assert np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() > 0
    # the same anatomical angles bend both hands the same way (mirror images)
    rng = np.random.default_rng(4)
    a = torch.as_tensor(sample_angles(builtin.limits.numpy(), 3, rng))
    kl = builtin(torch.zeros(3, 3), torch.einsum("jak,bja->bjk", builtin.joint_frames, a)[:, 1:].reshape(3, 45))[1]
    kr = right(torch.zeros(3, 3), torch.einsum("jak,bja->bjk", right.joint_frames, a)[:, 1:].reshape(3, 45))[1]
    assert torch.allclose(kr, kl * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64), atol=1e-9)


def test_load_hand_model_errors(tmp_path):
    with pytest.raises(HandModelError, match="unknown hand model"):
        load_hand_model("smplx")
    with pytest.raises(HandModelError, match="mano-dir"):
        load_hand_model("mano")
    with pytest.raises(HandModelError, match="no MANO_LEFT.pkl"):
        load_hand_model("mano", mano_dir=tmp_path)
    with pytest.raises(HandModelError, match="side"):
        load_hand_model("builtin", side="middle")


# --------------------------------------------------------------------------------------
# MANO loader (synthetic file)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", [0, 2])
def test_mano_pkl_is_read_without_chumpy(tmp_path, protocol):
    path, data, shapedirs = write_fake_mano(tmp_path / "MANO_LEFT.pkl", protocol=protocol)
    assert "chumpy" not in sys.modules
    arrays = read_mano_pkl(path)
    assert arrays["v_template"].shape == (778, 3) and arrays["shapedirs"].shape == (778, 3, 10)
    assert arrays["posedirs"].shape == (778, 3, 135) and arrays["J_regressor"].shape == (16, 778)
    assert arrays["weights"].shape == (778, 16) and arrays["f"].shape == (1538, 3)
    assert np.array_equal(arrays["shapedirs"], shapedirs)  # came out of the chumpy stub
    assert np.allclose(arrays["J_regressor"], data["J_regressor"])  # sparse -> dense


def test_mano_model_cache_sign_fix_pca_and_mean(mano_dir):
    left = MANO(mano_dir, side="left", dtype=torch.float64)
    assert left.cache_path == mano_dir / "MANO_LEFT.npz" and left.cache_path.is_file()
    raw = read_mano_pkl(mano_dir / "MANO_LEFT.pkl")
    assert np.allclose(left.shapedirs[:, 0].numpy(), -raw["shapedirs"][:, 0])  # left-hand sign fix
    assert np.allclose(left.shapedirs[:, 1:].numpy(), raw["shapedirs"][:, 1:])
    right = MANO(mano_dir, side="right", dtype=torch.float64)
    assert np.allclose(right.shapedirs.numpy(), read_mano_pkl(mano_dir / "MANO_RIGHT.pkl")["shapedirs"])
    # cache round trip: the second load reads the .npz and gives the same model
    again = MANO(mano_dir, side="left", dtype=torch.float64)
    arrays, cache = load_mano_arrays(mano_dir / "MANO_LEFT.pkl")
    assert cache == left.cache_path and torch.equal(again.posedirs, left.posedirs)

    rng = np.random.default_rng(0)
    go, coeffs = torch.as_tensor(rng.normal(0, 0.3, (2, 3))), torch.as_tensor(rng.normal(0, 0.5, (2, 6)))
    pca = MANO(mano_dir, side="left", use_pca=True, num_pca_comps=6, dtype=torch.float64)
    full = coeffs @ pca.hands_components[:6]
    assert torch.allclose(pca(go, coeffs)[0], left(go, full)[0])
    mean = MANO(mano_dir, side="left", flat_hand_mean=False, dtype=torch.float64)
    assert torch.allclose(mean(go, torch.zeros(2, 45))[0], left(go, mean.hands_mean.expand(2, 45))[0])
    # rest pose reproduces the template; keypoints take MANO's tips
    v, k = left(torch.zeros(1, 3), torch.zeros(1, 45))
    assert torch.allclose(v[0], left.v_template, atol=1e-12)
    assert torch.allclose(k[0, [4, 8, 12, 16, 20]], v[0, list(MANO_TIP_VERTICES)])
    # a changed pkl invalidates the cache
    write_fake_mano(mano_dir / "MANO_LEFT.pkl", seed=5)
    assert not np.allclose(load_mano_arrays(mano_dir / "MANO_LEFT.pkl")[0]["hands_mean"], arrays["hands_mean"])


def test_mano_cache_falls_back_to_cache_dir(tmp_path):
    path, _, _ = write_fake_mano(tmp_path / "m" / "MANO_LEFT.pkl")
    model = load_hand_model("mano", mano_dir=path, cache_dir=tmp_path / "cache")
    assert model.cache_path == tmp_path / "cache" / "MANO_LEFT.npz" and model.num_vertices == 778


def test_mano_bad_files_name_the_file_and_the_problem(tmp_path):
    path, _, _ = write_fake_mano(tmp_path / "a" / "MANO_LEFT.pkl", drop=("posedirs",))
    with pytest.raises(HandModelError, match=r"MANO_LEFT.pkl: missing key\(s\) posedirs"):
        read_mano_pkl(path)
    path, _, _ = write_fake_mano(tmp_path / "b" / "MANO_LEFT.pkl", replace={"weights": np.zeros((778, 15))})
    with pytest.raises(HandModelError, match=r"MANO_LEFT.pkl: 'weights' has shape 778x15, expected 778x16"):
        load_hand_model("mano", mano_dir=path.parent)
    path, _, _ = write_fake_mano(tmp_path / "c" / "MANO_LEFT.pkl", replace={"v_template": np.zeros((700, 3))})
    with pytest.raises(HandModelError, match="'shapedirs' has shape 778x3x10, expected 700x3xL"):
        read_mano_pkl(path)
    junk = tmp_path / "d" / "MANO_LEFT.pkl"
    junk.parent.mkdir()
    junk.write_bytes(b"not a pickle at all")
    with pytest.raises(HandModelError, match="MANO_LEFT.pkl: not a readable MANO model file"):
        load_hand_model("mano", mano_dir=junk.parent)
    evil = tmp_path / "e" / "MANO_LEFT.pkl"
    evil.parent.mkdir()
    evil.write_bytes(pickle.dumps({"v_template": types.SimpleNamespace()}, protocol=2))
    with pytest.raises(HandModelError, match="refusing to load types.SimpleNamespace"):
        read_mano_pkl(evil)
