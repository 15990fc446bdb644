"""python -m smashg_torch.demo: end to end on small data, and its bad-input messages."""
import json

import numpy as np
import pytest
from conftest import run_module



@pytest.fixture
def small_data(small_builtin):
    return small_builtin


def no_motion_errors(root, holdout):
    """Per gesture, the errors (mm, wrist-centred, as in evaluation.clip_metrics) of standing
    still on the held-out clips: the current measured frame as the next one, against the clean
    next frame, and the first valid frame as the final pose."""
    from smashg_torch.data import load_dataset
    from smashg_torch.features import split_holdout

    dataset = load_dataset(root)
    rows = {}
    for i in split_holdout(dataset, holdout)[1]:
        clip = dataset.clips[i]
        k = 1000.0 * (clip.keypoints - clip.keypoints[:, :1])
        clean = 1000.0 * (clip.extra["keypoints_clean"] - clip.extra["keypoints_clean"][:, :1])
        pair = clip.mask[:-1] & clip.mask[1:]
        valid = np.flatnonzero(clip.mask)
        rows.setdefault(clip.label, []).append({
            "one_step_clean": np.linalg.norm(k[:-1][pair] - clean[1:][pair], axis=-1).mean(),
            "final": np.linalg.norm(k[valid[-1]] - k[valid[0]], axis=-1).mean(),
        })
    return {g: {key: float(np.mean([r[key] for r in clips])) for key in clips[0]} for g, clips in rows.items()}


def test_demo_end_to_end(small_data, tmp_path):
    out = tmp_path / "demo"
    r = run_module(["smashg_torch.demo", "--out", str(out), "--data", str(small_data), "--holdout", "1", "--n-synth", "3",
             "--render", "ok,thumbs-up", "--no-default-model"], tmp_path)
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["per_gesture"]) == {"paper", "scissors", "thumbs_up", "ok", "call_me", "lets_drink"}
    static = no_motion_errors(small_data, holdout=1)
    for g, m in metrics["per_gesture"].items():
        # the learned model beats standing still on the held-out clip, with no slack: one step
        # ahead against the measured next frame and against the noise-free truth ...
        assert m["one_step"] < m["one_step_static"], g
        assert m["one_step_clean"] < static[g]["one_step_clean"], g
        # ... and its whole rollout ends nearer the true last pose than the first frame is
        assert np.isfinite(m["rollout"]) and 0 < m["final"] < static[g]["final"], g
    for name in ["fig3_vector_fields.png", "fig4_synthesis_ok.png", "fig5_speeds_ok.png", "end_poses.png", "summary.md"]:
        assert (out / name).stat().st_size > 1000, name
    assert "| **mean** |" in (out / "summary.md").read_text()
    syn = json.loads((out / "synthesis" / "ok" / "dataset.json").read_text())
    assert len(syn["clips"]) == 3 and syn["clips"][0]["frames"] == 31
    # the last stage: one real and one synthesised clip per asked gesture, fitted and rendered
    videos = sorted(p.name for p in (out / "videos").iterdir())
    assert videos == ["ok_real.mp4", "ok_synth.mp4", "thumbs_up_real.mp4", "thumbs_up_synth.mp4"]
    assert metrics["rendering"]["frames"] > 4 * 20 and "ok_synth.mp4" in (out / "summary.md").read_text()
    assert metrics["default_model"] is None  # --no-default-model


def test_the_demos_default_model_stage_settles_where_krr_does_not(small_data, tmp_path):
    """The stage the demo runs (without --no-default-model), on two gestures of the small data."""
    from smashg_torch.data import load_dataset
    from smashg_torch.data.dataset import Dataset
    from smashg_torch.features import FeatureSpec, split_holdout
    from smashg_torch.pipeline import default_markdown, default_model_checks

    full = load_dataset(small_data)
    two = Dataset([c for c in full.clips if c.label in ("paper", "thumbs_up")], ["paper", "thumbs_up"])
    train_idx, test_idx = split_holdout(two, 1)
    d = default_model_checks(two, FeatureSpec(), train_idx, test_idx, tmp_path)
    assert d["model"] == "eflow" and d["eflow"]["clips"] == 2
    assert d["eflow"]["far_starts_settled"] == 1.0 and d["eflow"]["settled_3x"] == 1.0
    assert d["krr"]["far_starts_settled"] < 1.0
    assert (tmp_path / "checkpoints" / "paper" / "eflow" / "model.json").is_file()
    assert "| eflow (the default) | " in default_markdown(d)


def test_demo_rejects_an_unknown_gesture_to_render(small_data, tmp_path, capsys):
    from conftest import run_main
    from smashg_torch import demo

    code, _, err = run_main(demo.main, ["--out", tmp_path / "o", "--data", small_data, "--render", "wave"], capsys)
    assert code == 2 and "unknown gesture(s) wave" in err and "Traceback" not in err


def test_demo_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    """From the shell: one error, exit 2, nothing written."""
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    r = run_module(["smashg_torch.demo", "--out", str(tmp_path / "o"), "--data", str(tmp_path / "junk")], tmp_path)
    assert r.returncode == 2 and "not a dataset" in r.stderr
    assert not (tmp_path / "o" / "metrics.json").exists()
