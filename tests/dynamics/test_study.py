"""``+experiment=study`` reproduces the study's code exactly, on hand data and on any state data."""
import numpy as np
import pytest
from sklearn.kernel_ridge import KernelRidge
from sklearn.preprocessing import StandardScaler

from smashg_torch.data.dataset import Clip, Dataset
from smashg_torch.features import FeatureSpec
from smashg_torch.features import clip_states
from smashg_torch.synthesis import rollout
from smashg_torch.dynamics.fitting import STUDY_STANDARDIZER, fit_models


def study_reference(trajectories, z0_raw, steps):
    """The study's pipeline as its code did it, written from its description: a
    StandardScaler per gesture fitted on the pair inputs, KernelRidge(rbf, alpha 0.1,
    gamma 0.01) from each standardised frame to the next, then z <- predict(z)."""
    pairs = [(t[i], t[i + 1]) for t in trajectories for i in range(len(t) - 1)
             if np.isfinite(t[i]).all() and np.isfinite(t[i + 1]).all()]  # no pair across a dropped frame
    X = np.array([a for a, _ in pairs])
    Y = np.array([b for _, b in pairs])
    scaler = StandardScaler().fit(X)
    krr = KernelRidge(alpha=0.1, kernel="rbf", gamma=0.01).fit(scaler.transform(X), scaler.transform(Y))
    z = [scaler.transform(z0_raw)]
    for _ in range(steps):
        z.append(krr.predict(z[-1]))
    return scaler.inverse_transform(np.stack(z, axis=1).reshape(-1, X.shape[1])).reshape(len(z0_raw), steps + 1, -1)


def state_data(rng, labels=("a", "b"), n=4, T=30, D=5):
    clips = []
    for k, lab in enumerate(labels):
        for i in range(n):
            t = np.linspace(0, 1, T)[:, None]
            x = np.sin((k + 1) * 3 * t + rng.standard_normal(D)) * (1 + k) + 0.05 * rng.standard_normal((T, D))
            clips.append(Clip(f"{lab}_{i}", lab, np.ones(T, bool), states=x * 10.0 ** np.arange(D)))
    return Dataset(clips, list(labels))


def _ours(dataset, label, spec):
    models = fit_models(dataset, list(dataset.labels), "krr", {"alpha": 0.1, "gamma": 0.01, "target": "next"}, spec,
                        standardizer=STUDY_STANDARDIZER)
    return models[label]


def test_study_setting_equals_the_study_code_on_state_data(rng):
    ds = state_data(rng)
    for label in ds.labels:
        model = _ours(ds, label, None)
        trajs = [c.states for c in ds.by_label(label)]
        z0_raw = trajs[0][:1] + rng.standard_normal((3, 5)) * 0.1 * trajs[0].std(0)
        ref = study_reference(trajs, z0_raw, 20)
        ours = model.standardizer.inverse(rollout(model, model.standardizer.transform(z0_raw), 20))
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_study_setting_equals_the_study_code_on_hand_features():
    from smashg_torch.data.synthetic import generate_dataset

    ds = generate_dataset(n_clips=3, seed=4, gestures=("ok", "scissors"))
    spec = FeatureSpec()
    model = _ours(ds, "ok", spec)
    trajs = [clip_states(c, spec) for c in ds.by_label("ok")]
    assert any(not c.mask.all() for c in ds.clips)  # dropped frames are part of the test
    z0 = trajs[0][np.isfinite(trajs[0]).all(1)][:1]
    ref = study_reference(trajs, z0, 15)
    ours = model.standardizer.inverse(rollout(model, model.standardizer.transform(z0), 15))
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    # the palm frame's zero features keep the tiny scale scikit-learn gives them
    assert (model.standardizer.scale < 1e-12).sum() == 3 and not model.standardizer.fixed.any()


def test_experiment_study_composes_the_study_setting():
    from smashg_torch.config import compose

    cfg = compose("train", ["+experiment=study"])
    assert dict(cfg.standardizer) == STUDY_STANDARDIZER
    assert cfg.model.name == "krr" and cfg.model.params.target == "next"
    assert cfg.model.params.alpha == 0.1 and cfg.model.params.gamma == 0.01
    default = compose("train", [])
    assert dict(default.standardizer) != STUDY_STANDARDIZER
