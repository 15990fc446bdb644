"""Calibration of one-step bands on data whose truth is known (a linear system), held-out
calibration per gesture, durations and the spread comparison."""
import math

import numpy as np
import pytest
import torch
from support.posterior import known_model, linear_clips

from smashg_torch.analysis.calibration import (band_coverage, coverage_of, durations, end_spread, heldout_calibration,
                                               nominal, spread_comparison)
from smashg_torch.data import Dataset
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.errors import ConfigError

A = np.array([[-0.1, 0.05], [-0.05, -0.1]])
SD = 0.3


def test_nominal_is_the_gaussian_share():
    assert nominal(2.0) == pytest.approx(0.9545, abs=1e-4)
    assert nominal(1.0) == pytest.approx(0.6827, abs=1e-4)


def test_the_true_model_is_calibrated_and_a_too_sure_one_is_not():
    clips = linear_clips(A, SD, n_clips=10, T=100, seed=1)
    true = band_coverage(known_model(A, 0.0, SD ** 2), clips)
    assert true["values"] == 10 * 99 * 2
    assert true["coverage"] == pytest.approx(nominal(), abs=0.015)  # binomial sd ~0.5 points
    assert true["joint"] == pytest.approx(nominal(), abs=0.02)
    assert true["rms"] == pytest.approx(1.0, abs=0.05)
    narrow = band_coverage(known_model(A, 0.0, SD ** 2 / 4), clips)  # half the true sd: a 1-sigma band
    assert narrow["coverage"] == pytest.approx(nominal(1.0), abs=0.03)
    assert narrow["rms"] == pytest.approx(2.0, abs=0.1)
    wide = band_coverage(known_model(A, 0.0, 4 * SD ** 2), clips)
    assert wide["coverage"] > 0.995 and wide["rms"] == pytest.approx(0.5, abs=0.03)


def test_a_gp_on_the_linear_system_is_calibrated_on_held_out_clips():
    """The issue's tolerance: within 5 points of 95% on clips it never saw."""
    torch.set_num_threads(1)
    train = Dataset(linear_clips(A, SD, n_clips=4, T=50, seed=2), ["x"])
    gp = fit_models(train, ["x"], "gp", {"method": "exact", "epochs": 40}, spec=None)["x"]
    held = band_coverage(gp, linear_clips(A, SD, n_clips=6, T=60, seed=3))
    assert abs(held["coverage"] - 0.95) <= 0.05, held
    assert 0.8 < held["rms"] < 1.2


def test_heldout_calibration_reports_every_gesture_and_overall():
    torch.set_num_threads(1)
    clips = linear_clips(A, SD, n_clips=4, T=25, seed=4, label="a") + linear_clips(-A, SD, n_clips=4, T=25, seed=5, label="b")
    out = heldout_calibration(Dataset(clips, ["a", "b"]), "gp", {"method": "exact", "epochs": 15}, folds=2, spec=None)
    assert set(out["per_gesture"]) == {"a", "b"} and out["folds"] == 2
    assert out["overall"]["pairs"] == sum(c["pairs"] for c in out["per_gesture"].values()) == 8 * 24
    assert 0.8 < out["overall"]["coverage"] <= 1.0


def test_coverage_counts_values_and_frames():
    u = np.array([[0.0, 0.0], [3.0, 0.0], [1.9, 1.9], [-2.1, 0.5]])
    c = coverage_of(u)
    assert c["coverage"] == pytest.approx(6 / 8)
    assert c["all_inside"] == pytest.approx(2 / 4)
    assert c["joint"] == pytest.approx(2 / 4)  # chi2_2 at 95.45%: 6.18; 1.9^2 * 2 = 7.22 is outside
    assert c["rms"] == pytest.approx(math.sqrt((9 + 2 * 1.9 ** 2 + 2.1 ** 2 + 0.25) / 8))


def test_durations_and_end_spread():
    tr = np.array([10.0, 8, 6, 4, 2, 0, 0])[None, :, None]
    assert durations(tr).tolist() == [4]  # first within 25% of 10 of the end
    assert durations(np.zeros((1, 5, 1))).tolist() == [0]
    assert end_spread(np.array([[0.0, 0.0], [2.0, 0.0]])) == pytest.approx(1.0)


def test_spread_comparison_on_a_known_model():
    clips = linear_clips(A, SD, n_clips=5, T=30, seed=6)
    r = spread_comparison(known_model(A, 0.01, SD ** 2), clips, samples=3, seed=0)
    assert r["real"]["n"] == 5 and r["sampled"]["n"] == 15 and r["mean"]["n"] == 5
    assert r["sampled"]["end_spread"] > r["mean"]["end_spread"] > 0
    assert r["end_spread_ratio"] == pytest.approx(r["sampled"]["end_spread"] / r["real"]["end_spread"])
    again = spread_comparison(known_model(A, 0.01, SD ** 2), clips, samples=3, seed=0)
    assert again["sampled"] == r["sampled"]


def test_a_model_without_a_posterior_is_refused():
    m = known_model(A)
    m.dynamics.step_variance = lambda Z, observation_noise=True: None
    with pytest.raises(ConfigError, match="no posterior"):
        band_coverage(m, linear_clips(A, SD, n_clips=1, T=5))
