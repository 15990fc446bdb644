"""Gesture sequences: the timeline, continuity at the switches, every segment its gesture, the dataset format."""
import numpy as np
import pytest
from support.gesture_models import six_gestures

from smashg_torch.errors import SmashgError
from smashg_torch.features import FeatureSpec
from smashg_torch.synthesis import synthesize
from smashg_torch.synthesis.fields import common_space
from smashg_torch.synthesis.sequence import (
    RETURN,
    frame_steps,
    plan_phases,
    recognise_segments,
    single_rollout_steps,
    start_state,
    switch_steps,
    synthesize_sequence,
)


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    return six_gestures(tmp_path_factory.mktemp("six"))


def test_the_timeline_has_a_return_before_every_gesture_but_the_first():
    phases = plan_phases(["a", "b", "a"], steps=10, return_steps=5)
    assert [(p["kind"], p["gesture"], p["start"], p["stop"]) for p in phases] == [
        ("gesture", "a", 0, 10), (RETURN, "b", 10, 15), ("gesture", "b", 15, 25), (RETURN, "a", 25, 30), ("gesture", "a", 30, 40)]
    assert [p["kind"] for p in plan_phases(["a", "b"], 10, 0)] == ["gesture", "gesture"]


def test_the_first_gesture_starts_and_runs_exactly_as_its_single_rollout(six):
    _, models, starts = six
    seq = synthesize_sequence(models, ["ok", "paper"], starts, n=2, sigma=0.1, seed=3, steps=12, return_steps=8, window=4, solver="rk4")
    single = synthesize(models["ok"], starts["ok"], n=2, sigma=0.1, seed=3, steps=12, solver="rk4")
    # before the first switch only ok's field acts (the blend starts at the switch)
    np.testing.assert_allclose(seq.z[:, :13], single.z, rtol=0, atol=1e-12)
    assert seq.starts == single.starts


def test_no_jump_at_a_switch_is_larger_than_inside_single_rollouts(six):
    _, models, starts = six
    gestures = ["scissors", "paper", "thumbs_up"]
    seq = synthesize_sequence(models, gestures, starts, n=3, seed=0, steps=30, return_steps=30, window=4, solver="rk4")
    single = single_rollout_steps(models, starts, gestures, 30, 1.0, "rk4")
    sw = switch_steps(seq)
    assert sw.shape == (3, 4)
    for k in range(1, len(seq.phases)):
        a, b = seq.phases[k - 1]["gesture"], seq.phases[k]["gesture"]
        assert (sw[:, k - 1] <= max(single[a], single[b])).all(), (k, sw[:, k - 1], single)
    # a hard switch straight to the next gesture's start would jump by the whole way back
    space = common_space(models)
    back = start_state(space, starts["paper"], FeatureSpec())
    hard = np.linalg.norm(seq.z[:, 29] - back, axis=1)
    assert (np.linalg.norm(np.diff(seq.z, axis=1), axis=2).max(axis=1) < hard).all()
    # the return arrives near the next gesture's start
    p = seq.phases[1]
    assert (np.linalg.norm(seq.z[:, p["stop"]] - back, axis=1) < 0.1 * hard).all()


def test_every_segment_is_recognised_as_its_gesture(six):
    _, models, starts = six
    seq = synthesize_sequence(models, ["ok", "lets_drink", "call_me"], starts, n=2, seed=1, steps=30, return_steps=30, solver="rk4")
    rows = recognise_segments(models, seq)
    assert len(rows) == 6 and all(r["recognised"] == r["gesture"] for r in rows), rows


def test_segments_labels_and_the_dataset_format(six):
    _, models, starts = six
    seq = synthesize_sequence(models, ["ok", "paper"], starts, n=2, steps=6, return_steps=4, window=2, solver="euler")
    assert seq.z.shape == (2, 17, 63) and seq.keypoints.shape == (2, 17, 21, 3)
    assert seq.segment.tolist() == [0] * 6 + [-1] * 4 + [1] * 7
    assert seq.switches == [6, 10]
    ds = seq.to_dataset(fps=15.0, model_name="krr")
    ds.validate()
    clip = ds.clips[0]
    assert clip.label == "ok+paper" and ds.labels == ["ok+paper"]
    assert clip.extra["segment_label"].tolist() == ["ok"] * 6 + [RETURN] * 4 + ["paper"] * 7
    assert clip.provenance["switches"] == [6, 10] and clip.provenance["gestures"] == ["ok", "paper"]
    assert frame_steps(seq).shape == (2, 16)


def test_bad_schedules_are_refused(six):
    _, models, starts = six
    with pytest.raises(SmashgError, match="must not be longer than a phase"):
        synthesize_sequence(models, ["ok", "paper"], starts, steps=3, return_steps=5, window=4)
    with pytest.raises(SmashgError, match="no model for gesture"):
        synthesize_sequence(models, ["ok", "rock"], starts)


def test_gestures_with_their_own_standardisers_are_combined_through_the_raw_features(six, tmp_path):
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import split_holdout

    ds, _, _ = six
    train_idx, _ = split_holdout(ds, 1)
    own = fit_models(ds, ["ok", "paper", "scissors"], "krr", spec=FeatureSpec(), train_idx=train_idx, standardizer={"per": "label"})
    starts = {g: [c for c in ds.by_label(g) if c.name in m.info["train_clips"]] for g, m in own.items()}
    assert not np.array_equal(own["ok"].standardizer.mean, own["paper"].standardizer.mean)
    seq = synthesize_sequence(own, ["ok", "paper"], starts, n=2, seed=1, steps=30, return_steps=30, solver="rk4")
    assert seq.settings["shared_standardizer"] is False
    single = synthesize(own["ok"], starts["ok"], n=2, seed=1, steps=30, solver="rk4")
    np.testing.assert_allclose(seq.z[:, :31], single.z, rtol=0, atol=1e-12)  # the first gesture's space is the common one
    # past the blend window the paper segment takes the step paper's own model takes from the same raw hand
    k = seq.phases[2]["start"] + 4  # past the blend window
    x = own["ok"].standardizer.inverse(seq.z[:, k])
    v_seq = (seq.z[:, k + 1] - seq.z[:, k])
    z_paper = own["paper"].standardizer.transform(x)
    from smashg_torch.dynamics import integrate

    z1 = integrate(own["paper"].field(), z_paper, 1, 1.0, "rk4").numpy()[:, 1]
    v_own = own["ok"].standardizer.transform(own["paper"].standardizer.inverse(z1)) - seq.z[:, k]
    np.testing.assert_allclose(v_seq, v_own, rtol=1e-6, atol=1e-8)
