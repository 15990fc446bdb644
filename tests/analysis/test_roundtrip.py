"""The closed loop on video, small: one short clip rendered, the shipped pose models run on it, recognised."""
import numpy as np
import pytest

from smashg_torch.analysis.roundtrip import (adapter_figure, aligned_error_mm, background_image, forearm_mesh, frame_pairs, render_and_extract, run_roundtrip,
                                             strip_figure, summary, table)
from smashg_torch.errors import SmashgError


def test_the_aligned_error_ignores_scale_rotation_and_offset(rng):
    from conftest import random_hand
    from scipy.spatial.transform import Rotation

    truth = random_hand(rng, (4,))
    R = Rotation.random(4, random_state=1).as_matrix()
    pred = 1.3 * np.einsum("bij,bkj->bki", R, truth) + 0.05
    err, scale = aligned_error_mm(pred, truth)
    assert np.allclose(err, 0.0, atol=1e-6) and np.allclose(scale, 1 / 1.3)
    err, _ = aligned_error_mm(pred + 0.002 * rng.standard_normal(pred.shape), truth)
    assert (err > 0.5).all() and (err < 5).all()


def test_the_forearm_leaves_the_wrist_away_from_the_fingers(rng):
    from conftest import random_hand

    hand = random_hand(rng)
    v, f = forearm_mesh(hand)
    assert f.max() < len(v) and f.min() >= 0
    along = (v - hand[0]) @ ((hand[0] - hand[9]) / np.linalg.norm(hand[0] - hand[9]))
    assert along.max() > 0.2 and along.min() > -0.02
    with pytest.raises(SmashgError, match="background"):
        background_image("stripes", (64, 48))


@pytest.mark.filterwarnings("ignore")
def test_a_rendered_clip_is_found_measured_and_recognised(tmp_path):
    import torch

    from smashg_torch.data.synthetic import generate_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec

    torch.set_num_threads(1)
    ds = generate_dataset(n_clips=3, seed=1)
    train = [i for i, c in enumerate(ds.clips) if not c.name.endswith("2")]
    models = fit_models(ds, ds.labels, "krr", spec=FeatureSpec(), train_idx=train)
    clip = next(c for c in ds.clips if c.name == "paper_002")
    rendered = render_and_extract([clip], tmp_path / "rt", background="dark", size=(480, 360))
    rows = run_roundtrip([clip], models, tmp_path / "rt", rendered=rendered)
    (row,) = rows
    assert (tmp_path / "rt" / "videos" / "paper" / "paper_002.mp4").is_file()
    assert row.found / row.frames >= 0.8  # MediaPipe finds the rendered hand (with its forearm)
    assert 1.0 < row.error_mm < 30.0  # aligned per-joint error, mm: close, but not the rendered truth itself
    assert 0.7 < row.scale < 1.4
    assert row.batch_truth == "paper"  # the rendered truth is recognised
    assert row.batch in models  # the recovered clip is recognised as something
    assert row.live_frame is None or row.live_frame < row.frames
    s = summary(rows)
    assert s["clips"] == 1 and 0.8 <= s["hand_found"] <= 1.0
    assert "hand found" in table(rows)
    # the strip of frames with the found landmarks drawn over them
    import cv2

    _, extracted, videos = rendered
    png = strip_figure(videos, extracted, [("paper", "paper_002")], tmp_path / "strip.png", width=160)
    img = cv2.imread(str(png))
    assert img.shape[1] == 3 * 160 and img.shape[0] > 50
    # the frame pairs an adapter learns from; the same render is reused, not made again
    pred, truth = frame_pairs(rendered)
    assert pred.shape == truth.shape and len(pred) >= row.found - 2 and np.isfinite(pred).all()
    video = videos / "paper" / "paper_002.mp4"
    stamp = video.stat().st_mtime_ns
    again = render_and_extract([clip], tmp_path / "rt", background="dark", size=(480, 360), reuse=True)
    assert video.stat().st_mtime_ns == stamp and np.array_equal(frame_pairs(again)[1], truth)
    from smashg_torch.pose.adapter import fit_adapter

    adapter = fit_adapter(pred, truth, "offset")
    assert np.median(aligned_error_mm(adapter.apply(pred), truth)[0]) < np.median(aligned_error_mm(pred, truth)[0])
    png = adapter_figure(rendered, adapter, [("paper", "paper_002"), ("paper", "missing")], tmp_path / "adapter.png")
    assert cv2.imread(str(png)).shape[1] > 150
    with pytest.raises(SmashgError, match="no frame"):
        adapter_figure(rendered, adapter, [("paper", "missing")], tmp_path / "none.png")
