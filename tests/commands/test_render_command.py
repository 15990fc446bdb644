"""The render command: bad input (one ``error:`` line, exit 2, nothing written), a missing GL
backend, a dataset folder's clip (fitted by a stand-in IK) and a POSES file rendered."""
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from smashg_torch import render as render_cmd
from smashg_torch.data import Clip, Dataset, save_dataset
from smashg_torch.data.dataset import save_clip
from smashg_torch.data.synthetic import make_clip
from smashg_torch.hand_model import ik
from smashg_torch.hand_model import poses as poses_file
from smashg_torch.hand_model.ik import fit_keypoints
from smashg_torch.hand_model.poses import save_poses
from smashg_torch.layout import BONES

sys.path.insert(0, str(ROOT / "tests" / "rendering"))
from test_render_pipeline import frames_of  # noqa: E402


def run_cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "smashg_torch.render", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


def clip_file(tmp_path, n=6):
    clip = make_clip("ok", np.random.default_rng(0))
    clip = Clip("ok_test", "ok", clip.mask[:n], keypoints=clip.keypoints[:n], fps=clip.fps)
    return save_clip(clip, tmp_path / "in" / "ok_test.npz")


def test_cli_bad_inputs(tmp_path):
    src = clip_file(tmp_path)
    out = tmp_path / "out"
    cases = [
        ([tmp_path / "missing.npz", "--out", out / "a.mp4"], "not found"),
        ([src, "--out", out / "a.mp4", "--backend", "vulkan"], "unknown backend"),
        ([src, "--out", out / "a.mp4", "--size", "640"], "--size"),
        ([src, "--out", out / "a.mp4", "--size", "641x480"], "even"),
        ([src, "--out", out / "a.avi"], ".mp4"),
        ([tmp_path / "in", "--out", out / "a.mp4"], "not a dataset"),
        ([src, "--gif"], "needs --out"),
    ]
    for args, message in cases:
        r = run_cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], (args, r.stderr)
        assert not out.exists()


def test_cli_explicit_gl_backend_missing(tmp_path):
    probe = subprocess.run([sys.executable, "-c", "from smashg_torch.rendering import MeshRenderer; MeshRenderer((64, 48), 'osmesa')"],
                           capture_output=True, text=True, cwd=ROOT, timeout=60)
    if probe.returncode == 0:
        pytest.skip("OSMesa works here, so it cannot stand for a missing GL backend")
    r = run_cli(clip_file(tmp_path), "--out", tmp_path / "out" / "a.mp4", "--backend", "osmesa")
    assert r.returncode == 2 and r.stderr.strip().startswith("error: backend 'osmesa' is not available"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


# --- fit + render -------------------------------------------------------------------------
def capsule_mesh(kp, radius=0.007, sides=8):
    """A stand-in hand mesh: an 8-sided tube along every bone (vertices (V, 3), faces (F, 3))."""
    verts, faces = [], []
    for p, c in BONES:
        a, b = kp[p], kp[c]
        d = (b - a) / np.linalg.norm(b - a)
        e1 = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
        ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
        base = sum(len(v) for v in verts)
        verts.append(np.concatenate([a + ring, b + ring]))
        for j in range(sides):
            k = (j + 1) % sides
            faces += [(base + j, base + k, base + sides + j), (base + k, base + sides + k, base + sides + j)]
    return np.concatenate(verts), np.asarray(faces)


@pytest.fixture
def standin_ik(monkeypatch):
    """A stand-in IK (the 'fit' is a tube mesh around the keypoints), so that the command's
    clip path is tested whatever the real fit does."""

    def fit_keypoints(keypoints, mask, hand=None, **kw):
        return {"target_keypoints": keypoints, "mask": mask}

    def poses_to_mesh(poses, device="cpu", hand=None):
        kp = np.asarray(poses["target_keypoints"])
        meshes = [capsule_mesh(k) if m else (np.full((20 * 16, 3), np.nan), None) for k, m in zip(kp, poses["mask"])]
        faces = next(f for _, f in meshes if f is not None)
        return np.stack([v for v, _ in meshes]), faces, kp

    monkeypatch.setattr(ik, "fit_keypoints", fit_keypoints)
    monkeypatch.setattr(poses_file, "poses_to_mesh", poses_to_mesh)


def test_cli_dataset_clip_with_standin_fit(tmp_path, standin_ik, capsys):
    clip = make_clip("ok", np.random.default_rng(3))
    n = 5
    short = Clip("ok_short", "ok", clip.mask[:n], keypoints=clip.keypoints[:n], fps=clip.fps)
    save_dataset(Dataset([short], ["ok"]), tmp_path / "data")
    out = tmp_path / "out" / "ok.mp4"
    code = render_cmd.main([str(tmp_path / "data"), "--clip", "ok_short", "--out", str(out), "--gif",
                            "--side-by-side", "--size", "320x240", "--backend", "matplotlib"])
    assert code == 0
    assert frames_of(out) == (n, (644, 240))
    assert (tmp_path / "out" / "ok.gif").is_file()
    assert "backend matplotlib" in capsys.readouterr().out


def test_cli_renders_poses_file(tmp_path, capsys):
    clip = make_clip("paper", np.random.default_rng(1))
    save_poses(tmp_path / "POSES.npz", fit_keypoints(clip.keypoints[:6], clip.mask[:6], iters=5))
    out = tmp_path / "p.mp4"
    code = render_cmd.main([str(tmp_path / "POSES.npz"), "--out", str(out), "--size", "320x240", "--max-frames", "3"])
    assert code == 0 and frames_of(out) == (3, (320, 240))
    assert "wrote" in capsys.readouterr().out
