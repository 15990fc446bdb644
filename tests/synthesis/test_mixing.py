"""Mixing gesture fields: weights checked, weight one is the gesture's own rollout exactly, 0.5/0.5 the average field."""
import numpy as np
import pytest
from support.gesture_models import six_gestures

from smashg_torch.errors import ConfigError
from smashg_torch.synthesis import synthesize
from smashg_torch.synthesis.mixing import (
    main_gesture,
    mix_end_poses,
    mix_label,
    mixed_model,
    parse_mix,
)


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    return six_gestures(tmp_path_factory.mktemp("six_mix"))


@pytest.mark.parametrize("solver", ["map", "euler", "rk4"])
def test_weight_one_is_exactly_the_single_gestures_rollout(six, solver):
    _, models, starts = six
    for mix in ([("ok", 1.0), ("paper", 0.0)], [("paper", 0.0), ("ok", 1.0)]):
        m = mixed_model(models, mix)
        a = synthesize(m, starts["ok"], n=3, sigma=0.1, seed=2, steps=15, solver=solver)
        b = synthesize(models["ok"], starts["ok"], n=3, sigma=0.1, seed=2, steps=15, solver=solver)
        assert np.array_equal(a.z, b.z) and np.array_equal(a.keypoints, b.keypoints)


def test_an_even_mix_is_the_average_field(six, rng):
    _, models, _ = six
    m = mixed_model(models, [("ok", 0.5), ("paper", 0.5)])
    z = rng.normal(size=(6, models["ok"].dim))
    np.testing.assert_allclose(m.f(z), 0.5 * (models["ok"].f(z) + models["paper"].f(z)), rtol=1e-12, atol=1e-12)
    import torch

    with torch.no_grad():
        ft = m.field().f(torch.as_tensor(z)).numpy()
    np.testing.assert_allclose(ft, 0.5 * (models["ok"].f(z) + models["paper"].f(z)), rtol=1e-9, atol=1e-9)
    assert m.gesture == "ok0.5+paper0.5" and m.dynamics.params()["mix"] == {"ok": 0.5, "paper": 0.5}


def test_the_mix_is_parsed_and_checked():
    labels = ["ok", "paper", "thumbs_up"]
    assert parse_mix("ok:0.25, paper:0.75", labels) == [("ok", 0.25), ("paper", 0.75)]
    assert parse_mix("OK:1", labels) == [("ok", 1.0)]
    assert parse_mix("thumbs-up:0.3,ok:0.7", labels)[0] == ("thumbs_up", 0.3)
    assert main_gesture([("ok", 0.5), ("paper", 0.5)]) == "ok" and main_gesture([("ok", 0.2), ("paper", 0.8)]) == "paper"
    assert mix_label([("ok", 0.5), ("paper", 0.5)]) == "ok0.5+paper0.5"
    for text, msg in (("ok:0.5,paper:0.6", "sum to 1"), ("ok:1.5,paper:-0.5", ">= 0"), ("ok", "not LABEL:WEIGHT"),
                      ("ok:x", "not a number"), ("rock:1", "unknown gesture 'rock'"), ("ok:0.5,ok:0.5", "more than once"),
                      ("", "give LABEL:WEIGHT"), ("ok:nan,paper:1", "finite")):
        with pytest.raises(ConfigError, match=msg):
            parse_mix(text, labels)


def test_end_poses_move_from_one_gesture_to_the_other(six):
    _, models, starts = six
    kp, ends = mix_end_poses(models, "ok", "paper", starts["ok"], weights=(0.0, 0.5, 1.0), steps=30)
    assert kp.shape == (3, 21, 3)
    d_ok = np.linalg.norm(ends - ends[0], axis=1)
    d_paper = np.linalg.norm(ends - ends[2], axis=1)
    assert d_ok[1] < d_ok[2] and d_paper[1] < d_paper[0]  # the half mix lies between the two
