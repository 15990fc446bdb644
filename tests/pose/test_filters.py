"""The one-euro filter against jitter (smashg_torch.pose.filters): jitter cut while moving and at
rest, constants passed, steps followed, segments restarted at gaps."""
import numpy as np
import pytest

from smashg_torch.pose.filters import OneEuroFilter, filter_segments, jitter, runs


def test_one_euro_filter_reduces_jitter_and_passes_a_constant():
    rng = np.random.default_rng(0)
    t = np.arange(300) / 30.0
    truth = np.stack([0.05 * np.sin(2 * np.pi * 0.5 * t), 0.02 * np.cos(2 * np.pi * 0.3 * t)], axis=1)
    noisy = truth + rng.normal(0, 0.003, truth.shape)
    smooth = OneEuroFilter().filter_sequence(noisy, t)  # defaults: for metres
    # moving (up to 16 cm/s): jitter more than halved, and closer to the truth despite the lag
    assert jitter(smooth) < 0.5 * jitter(noisy), (jitter(smooth), jitter(noisy))
    assert np.sqrt(np.mean((smooth - truth) ** 2)) < 0.95 * np.sqrt(np.mean((noisy - truth) ** 2))
    # at rest the cut-off stays low: the jitter is cut about five-fold
    still = 0.1 + rng.normal(0, 0.003, (300, 21, 3))
    assert jitter(OneEuroFilter().filter_sequence(still, t)) < 0.3 * jitter(still)
    const = np.full((50, 21, 3), 0.123)
    assert np.array_equal(OneEuroFilter(freq=30).filter_sequence(const), const)
    # a step is followed: after half a second the filter is within 5 % of the new value
    step = np.r_[np.zeros(15), np.ones(30)]
    out = OneEuroFilter(freq=30).filter_sequence(step)
    assert out[14] == 0 and 0 < out[15] < 1 and abs(out[-1] - 1) < 0.05
    # segments restart after an invalid frame; invalid frames come back unchanged
    valid = np.ones(len(noisy), bool)
    valid[100:105] = False
    seg = filter_segments(noisy, valid, t)
    assert np.array_equal(seg[100:105], noisy[100:105]) and np.array_equal(seg[105], noisy[105])
    assert runs(valid) == [(0, 100), (105, 300)]
    with pytest.raises(ValueError):
        OneEuroFilter(min_cutoff=0)
    with pytest.raises(ValueError):
        OneEuroFilter()(np.zeros(3))  # neither a time stamp nor a frequency
