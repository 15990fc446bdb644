"""The valid state space (fixed features, start noise, bone projection) and the hand-validity metrics."""
import numpy as np
import pytest

from smashg_torch.analysis import validity as V
from smashg_torch.dynamics import Standardizer, load_model
from smashg_torch.dynamics.base import GestureModel
from smashg_torch.features import FeatureSpec, encode
from smashg_torch.synthesis import project_bones, start_noise, synthesize
from smashg_torch.dynamics.fitting import fit_models, fit_standardizer

#: the three palm-frame components that are zero by construction
ZERO_BY_CONSTRUCTION = ("index_mcp.y", "index_mcp.z", "pinky_mcp.y")


@pytest.fixture(scope="module")
def hands():
    from smashg_torch.data.synthetic import generate_dataset

    ds = generate_dataset(n_clips=4, seed=5, gestures=("ok", "paper"))
    models = fit_models(ds, ["ok", "paper"], "krr", spec=FeatureSpec())
    return ds, models


def test_the_zero_features_are_fixed_and_nothing_else(hands):
    _, models = hands
    std = models["ok"].standardizer
    names = FeatureSpec().names()
    assert sorted(np.array(names)[std.fixed]) == sorted(ZERO_BY_CONSTRUCTION)
    z = std.transform(np.ones((2, len(names))))
    assert np.all(z[:, std.fixed] == 0)
    # whatever z holds there, the raw feature stays the constant
    raw = std.inverse(np.full((2, len(names)), 5.0))
    np.testing.assert_array_equal(raw[:, std.fixed], np.broadcast_to(std.mean[std.fixed], (2, 3)))


def test_noise_and_dynamics_cannot_move_fixed_features(hands):
    _, models = hands
    m = models["ok"]
    eps = start_noise(m, 100, 0.5, np.random.default_rng(0))
    assert np.all(eps[:, m.standardizer.fixed] == 0) and eps[:, m.standardizer.free].std() == pytest.approx(0.5, rel=0.1)
    z = np.random.default_rng(1).standard_normal((7, m.dim))
    assert np.all(m.f(z)[:, m.standardizer.fixed] == 0)
    import torch

    with torch.no_grad():
        assert torch.all(m.field().f(torch.as_tensor(z))[:, torch.as_tensor(m.standardizer.fixed)] == 0)


def test_span_noise_lies_in_the_span_of_the_gesture(hands):
    ds, models = hands
    m = models["ok"]
    from smashg_torch.features import clip_states

    frames = np.concatenate([m.standardizer.transform(clip_states(c, FeatureSpec())) for c in ds.by_label("ok")])
    frames = frames[np.isfinite(frames).all(axis=1)]
    eps = start_noise(m, 200, 0.1, np.random.default_rng(0), "span", frames)
    centred = frames - frames.mean(0)
    _, s, Vt = np.linalg.svd(centred, full_matrices=False)
    basis = Vt[s > 1e-9 * s[0]]
    residual = eps - (eps @ basis.T) @ basis
    assert np.abs(residual).max() < 1e-9 * np.abs(eps).max()
    assert eps.std() > 0


def test_standardizer_saved_and_loaded_with_its_fixed_mask(hands, tmp_path):
    _, models = hands
    m = models["ok"]
    m.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    np.testing.assert_array_equal(back.standardizer.fixed, m.standardizer.fixed)
    z = np.random.default_rng(0).standard_normal((5, m.dim))
    np.testing.assert_array_equal(back.step(z), m.step(z))


def test_sklearn_mode_is_exactly_standard_scaler(rng):
    from sklearn.preprocessing import StandardScaler

    X = rng.standard_normal((50, 4))
    X[:, 2] = 1e-18 * rng.standard_normal(50)  # constant up to rounding, as the palm frame's zeros
    X[:, 3] = 0.25
    ours = Standardizer.fit(X, constant="sklearn")
    ref = StandardScaler().fit(X)
    np.testing.assert_array_equal(ours.mean, ref.mean_)
    np.testing.assert_array_equal(ours.scale, ref.scale_)
    np.testing.assert_array_equal(ours.transform(X), ref.transform(X))
    assert not ours.fixed.any()
    fixed = Standardizer.fit(X)
    assert list(fixed.fixed) == [False, False, True, True]


def test_standardizer_fit_on_inputs_skips_last_frames_and_gaps():
    a = np.arange(10.0)[:, None] * np.ones((1, 2))
    a[4] = np.nan
    st = fit_standardizer([a], {"fit_on": "inputs"})
    inputs = a[[0, 1, 2, 5, 6, 7, 8]]  # frames with a valid successor
    np.testing.assert_allclose(st.mean, inputs.mean(0))
    st_all = fit_standardizer([a], {"fit_on": "frames"})
    np.testing.assert_allclose(st_all.mean, np.nanmean(a, axis=0))


def test_bad_standardizer_settings_are_one_clear_error():
    from smashg_torch.errors import ConfigError

    with pytest.raises(ConfigError, match="standardizer.per must be one of shared, label"):
        fit_standardizer([np.zeros((3, 2))], {"per": "clip"})
    with pytest.raises(ConfigError, match="unknown standardizer setting"):
        fit_standardizer([np.zeros((3, 2))], {"scale": 1})


def test_per_label_standardizer(hands):
    ds, _ = hands
    models = fit_models(ds, ["ok", "paper"], "krr", spec=FeatureSpec(), standardizer={"per": "label"})
    assert not np.allclose(models["ok"].standardizer.mean, models["paper"].standardizer.mean)


# ---------------------------------------------------------------------------------------
# metrics


def _broken_model(m: GestureModel) -> GestureModel:
    """The same model with the old standardiser: scale 1 and nothing fixed on the zero features."""
    std = Standardizer(m.standardizer.mean.copy(), m.standardizer.scale.copy())
    return GestureModel(m.dynamics, std, m.gesture, m.feature_spec, m.info)


def test_metrics_tell_a_broken_synthesis_from_a_valid_one(hands):
    ds, models = hands
    m = models["ok"]
    clips = ds.by_label("ok")
    refs = {c.name: c.keypoints[c.mask] for c in clips}
    real = V.validity_of([c.keypoints[c.mask] for c in clips], ik=False)
    good = synthesize(m, clips, n=6, steps=15, seed=0)
    bad = synthesize(_broken_model(m), clips, n=6, steps=15, seed=0)
    g = V.validity_of(list(good.keypoints), m, list(good.z), ik=False, refs=[refs[s] for s in good.starts])
    b = V.validity_of(list(bad.keypoints), _broken_model(m), list(bad.z), ik=False, refs=[refs[s] for s in bad.starts])
    # the valid one keeps the palm about as rigid as the data's jitter allows ...
    assert g["palm_mm"] < 2 * real["palm_mm"]
    assert g["consistency"] < 1e-9
    # ... the noise on the zero features of the old standardiser breaks it many times over
    assert b["palm_mm"] > 5 * real["palm_mm"]
    assert b["consistency"] > 0.1


def test_consistency_flags_a_folded_palm(hands):
    _, models = hands
    m = models["ok"]
    names = FeatureSpec().names()
    z = np.zeros((1, m.dim))
    assert V.consistency(m, z) < 1e-9
    raw = m.standardizer.inverse(z)
    raw[0, names.index("index_mcp.x")] *= -1  # the index knuckle behind the wrist
    assert V.consistency(m, m.standardizer.transform(raw)) > 0.5


def test_bone_projection_keeps_the_start_hands_lengths(hands):
    ds, models = hands
    m = models["paper"]
    clips = ds.by_label("paper")
    free = synthesize(m, clips, n=3, steps=12, seed=1, sigma=0.3)
    proj = synthesize(m, clips, n=3, steps=12, seed=1, sigma=0.3, project="bones")
    starts = {c.name: c.keypoints[np.flatnonzero(c.mask)[0]] for c in clips}
    for i, name in enumerate(proj.starts):
        L = V.bone_lengths(proj.keypoints[i])
        np.testing.assert_allclose(L, np.broadcast_to(V.bone_lengths(starts[name]), L.shape), atol=1e-12)
    assert np.abs(V.bone_lengths(free.keypoints) - V.bone_lengths(proj.keypoints)).max() > 1e-4
    # the projected states are the projected hands' features
    np.testing.assert_allclose(encode(proj.keypoints, FeatureSpec()), proj.states, atol=1e-9)
    # bone directions are the dynamics' own
    from smashg_torch.features import bone_vectors

    bf, bp = bone_vectors(free.keypoints), bone_vectors(proj.keypoints)
    cos = (bf * bp).sum(-1) / np.linalg.norm(bf, axis=-1) / np.linalg.norm(bp, axis=-1)
    assert cos.min() > 1 - 1e-9


def test_project_bones_rescales_each_bone():
    from smashg_torch.features import bone_vectors

    rng = np.random.default_rng(0)
    kp = rng.standard_normal((2, 3, 21, 3))
    L = np.full((2, 20), 0.05)
    out = project_bones(kp, L)
    np.testing.assert_allclose(np.linalg.norm(bone_vectors(out), axis=-1), 0.05)
    np.testing.assert_array_equal(out[..., 0, :], kp[..., 0, :])


def test_joint_limit_metric_sees_a_finger_bent_backwards(hands):
    ds, _ = hands
    clip = ds.by_label("paper")[0]
    kp = clip.keypoints[clip.mask][-4:].copy()
    ok_mean, ok_share, ok_mm = V.joint_limits(kp)
    # bend the index finger's last two bones back over the hand
    bad = kp.copy()
    wrist, mcp, pip = bad[:, 0], bad[:, 5], bad[:, 6]
    back = mcp + (mcp - pip)
    bad[:, 7] = back + 0.3 * (back - wrist)
    bad[:, 8] = bad[:, 7] + 0.5 * (bad[:, 7] - pip)
    bad_mean, bad_share, bad_mm = V.joint_limits(bad)
    assert ok_mean < V.LIMIT_TOL_DEG and ok_share < 0.5
    assert bad_mean > 3 * ok_mean and bad_share > ok_share and bad_mm > ok_mm


def test_a_rigid_palm_with_moving_fingers_scores_about_zero():
    """Palm rigidity looks at the palm only: the generator's noise-free paper clip (fist to open
    hand, the fingers travel several cm) turned and moved about scores ~0; the same clip with
    one knuckle pushed 5 mm in half of its frames does not."""
    from smashg_torch.analysis.validity import palm_rigidity
    from smashg_torch.data.synthetic import generate_dataset
    from smashg_torch.features import euler_to_matrix

    clip = next(c for c in generate_dataset(n_clips=1, seed=3).clips if c.label == "paper")
    kp = np.asarray(clip.extra["keypoints_clean"], dtype=np.float64)
    assert np.linalg.norm(kp[-1, 8] - kp[0, 8] - (kp[-1, 0] - kp[0, 0])) > 0.03  # the index tip moves > 3 cm
    T = len(kp)
    import torch

    R = euler_to_matrix(torch.as_tensor(np.stack([np.linspace(0, 0.6, T), np.linspace(0, -0.4, T), np.linspace(0, 0.3, T)], axis=1))).numpy()
    moved = np.einsum("tij,tkj->tki", R, kp) + np.linspace(0, 0.1, T)[:, None, None]
    assert palm_rigidity(moved) < 0.05  # mm
    bent = moved.copy()
    bent[: T // 2, 5] += 0.005  # the index knuckle, 5 mm off in half the frames
    assert palm_rigidity(bent) > 0.5
