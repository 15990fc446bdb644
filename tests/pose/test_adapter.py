"""The skeleton adapter: a known distortion recovered exactly, save/load, bad input refused."""
import numpy as np
import pytest

from smashg_torch.errors import SmashgError
from smashg_torch.pose.adapter import SkeletonAdapter, fit_adapter, load_adapter

D = 63
# input coordinates that are always (near) zero in the palm frame: the wrist (origin), the
# index knuckle's y and z (it lies on +x), the pinky knuckle's y (it lies in the x-z plane)
DEAD = [0, 1, 2, 16, 17, 52]


def _hands(rng, n):
    from conftest import random_hand
    from scipy.spatial.transform import Rotation

    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    return np.einsum("nij,nkj->nki", R, random_hand(rng, (n,))) + 0.3 * rng.standard_normal((n, 1, 3))


def _known(rng, form):
    """A distortion the fit can identify: near the identity, the dead inputs kept, the wrist kept at the origin."""
    W = np.vstack([np.eye(D), np.zeros((1, D))])
    if form == "linear":
        W[:D] += 0.05 * rng.standard_normal((D, D))
    else:
        for j in range(1, 21):
            W[3 * j:3 * j + 3, 3 * j:3 * j + 3] += 0.1 * rng.standard_normal((3, 3))
    W[D] = 0.01 * rng.standard_normal(D)
    W[:, :3] = 0.0
    W[DEAD] = np.eye(D + 1, D)[DEAD]
    return SkeletonAdapter(W, form)


@pytest.mark.parametrize("form", ["linear", "joint-affine"])
def test_a_known_affine_distortion_is_recovered_exactly(rng, form):
    known = _known(rng, form)
    pred = _hands(rng, 150)
    truth = known.apply(pred)
    assert np.abs(truth - pred).max() > 0.005  # a real distortion
    fitted = fit_adapter(pred, truth, form, ridge=0.0)
    assert fitted.frames == 150 and fitted.form == form
    assert np.allclose(fitted.weights, known.weights, atol=1e-8)
    fresh = _hands(rng, 5)
    assert np.allclose(fitted.apply(fresh), known.apply(fresh), atol=1e-10)
    # the wrist stays where it is, the map is the same in any camera orientation
    assert np.allclose(fitted.apply(fresh)[:, 0], fresh[:, 0])


def test_the_offset_form_and_the_identity(rng):
    pred = _hands(rng, 40)
    same = SkeletonAdapter.identity()
    assert np.allclose(same.apply(pred), pred)
    shift = SkeletonAdapter.identity().weights.copy()
    shift[D, 3:] = 0.004
    truth = SkeletonAdapter(shift, "offset").apply(pred)
    fitted = fit_adapter(pred, truth, "offset")
    assert np.allclose(fitted.weights, shift, atol=1e-12)
    # a strong ridge pulls the linear form to identity plus the mean offset
    assert np.allclose(fit_adapter(pred, truth, "linear", ridge=1e9).weights, shift, atol=1e-6)


def test_frames_with_nan_pass_through_and_are_left_out_of_the_fit(rng):
    pred = _hands(rng, 30)
    truth = pred.copy()
    truth[3] = np.nan
    pred[5, 7] = np.nan
    fitted = fit_adapter(pred, truth, "joint-affine")
    assert fitted.frames == 28
    out = fitted.apply(pred)
    assert np.array_equal(out[5], pred[5], equal_nan=True) and np.isfinite(np.delete(out, 5, axis=0)).all()
    assert fitted.apply(pred[0]).shape == (21, 3)  # one frame


def test_save_and_load_round_trip(rng, tmp_path):
    pred = _hands(rng, 80)
    fitted = fit_adapter(pred, _known(rng, "linear").apply(pred), "linear", ridge=1e-3)
    path = fitted.save(tmp_path / "a.npz")
    back = load_adapter(path)
    assert (back.form, back.ridge, back.frames) == ("linear", 1e-3, 80)
    assert np.array_equal(back.weights, fitted.weights)
    assert np.array_equal(back.apply(pred), fitted.apply(pred))
    with np.load(path, allow_pickle=False) as z:  # plain arrays, no pickle
        assert str(z["format"]) == "smashg-skeleton-adapter"


def test_bad_input_is_refused(rng, tmp_path):
    pred = _hands(rng, 10)
    with pytest.raises(SmashgError, match="form"):
        fit_adapter(pred, pred, "cubic")
    with pytest.raises(SmashgError, match="ridge"):
        fit_adapter(pred, pred, "linear", ridge=-1)
    with pytest.raises(SmashgError, match="shape"):
        fit_adapter(pred, pred[:5])
    with pytest.raises(SmashgError, match=r"\(\.\.\., 21, 3\)"):
        SkeletonAdapter.identity().apply(np.zeros((4, 20, 3)))
    with pytest.raises(SmashgError, match="no frame"):
        fit_adapter(pred, np.full_like(pred, np.nan))
    flat = pred.copy()
    flat[2, 5] = flat[2, 0]  # the index knuckle on the wrist: no palm frame
    with pytest.raises(SmashgError, match="degenerate palm"):
        SkeletonAdapter.identity().apply(flat)
    with pytest.raises(SmashgError, match="weights"):
        SkeletonAdapter(np.zeros((63, 63)))
    with pytest.raises(SmashgError, match=".npz"):
        SkeletonAdapter.identity().save(tmp_path / "a.txt")
    assert not (tmp_path / "a.txt").exists()
    with pytest.raises(SmashgError, match="not found"):
        load_adapter(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", weights=np.zeros(3))
    with pytest.raises(SmashgError, match="not a skeleton adapter"):
        load_adapter(tmp_path / "other.npz")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "obj.npz").write_bytes((tmp_path / "obj.npy").read_bytes())
    with pytest.raises(SmashgError, match="not a readable"):
        load_adapter(tmp_path / "obj.npz")
