from pathlib import Path

import numpy as np
import pytest

from smashg_torch.layout import BONES

#: the repository's root folder and the tests' fixture files, wherever a test file sits under tests/
ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"


def random_hand(rng: np.random.Generator, batch=(), scale=0.08) -> np.ndarray:
    """Plausible-ish random hands (..., 21, 3): knuckles spread in a plane, random bones."""
    base = np.zeros((21, 3))
    knuckles = {5: (-0.02, -0.08, 0.0), 9: (0.0, -0.082, 0.0), 13: (0.018, -0.076, 0.0), 17: (0.034, -0.068, 0.0), 1: (-0.025, -0.025, -0.01)}
    out = np.broadcast_to(base, (*batch, 21, 3)).copy()
    for p, c in BONES:
        if c in knuckles:
            out[..., c, :] = np.array(knuckles[c]) + 0.003 * rng.standard_normal((*batch, 3))
        else:
            step = rng.standard_normal((*batch, 3))
            step *= 0.03 * scale / 0.08 / np.linalg.norm(step, axis=-1, keepdims=True)
            out[..., c, :] = out[..., p, :] + step
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def run_python(args, cwd, timeout=300):
    """``python ARGS`` in a subprocess from ``cwd``, this checkout first on the path; returns the
    CompletedProcess (text output captured)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def run_module(args, cwd, timeout=300):
    """``python -m ARGS`` (e.g. ``["smashg_torch.train", "gesture=ok"]``) as :func:`run_python`."""
    return run_python(["-m", *args], cwd, timeout)


@pytest.fixture(scope="session")
def small_builtin(tmp_path_factory):
    """The built-in generator's data, 4 clips per gesture (seed 5), for end-to-end command tests
    (read only: a test that changes data makes its own)."""
    from smashg_torch.data.synthetic import write_builtin_dataset

    root = tmp_path_factory.mktemp("small_builtin") / "builtin"
    write_builtin_dataset(root, n_clips=4, seed=5)
    return root


def run_main(main, argv, capsys):
    """Run a command's ``main(argv)`` in-process; returns (exit code, stdout, stderr)."""
    try:
        main([str(a) for a in argv])
        code = 0
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def read_message(s):
    """The pose server's next message on socket ``s`` (wire format in smashg_torch.pose.wire):
    (type, flags, id, JSON body), or None at the end of the stream."""
    import json

    from smashg_torch.pose.wire import HEADER, MAGIC

    def exactly(n):
        data = b""
        while len(data) < n:
            chunk = s.recv(n - len(data))
            if not chunk:
                return None
            data += chunk
        return data

    header = exactly(HEADER.size)
    if header is None:
        return None
    magic, _, msg_type, flags, rid, length = HEADER.unpack(header)
    assert magic == MAGIC
    body = exactly(length) if length else b""
    return msg_type, flags, rid, json.loads(body) if body else {}


@pytest.fixture(scope="session")
def small_krr(tmp_path_factory):
    """A folder with small hand data and a trained krr model for 'ok', shared by the rollout and
    compare tests (a test module may add folders of its own beside these, never change them):

    - ``hand/``: the built-in generator's data, 3 clips per gesture (seed 1); ``ckpt/ok/krr/``:
      kernel ridge on it (the last clip of each gesture held out);
    - ``ckpt_6d/ok/krr/``: the same model with a feature configuration (6d: 66 values) that does
      not match its dimension (63);
    - ``states/``: 4-D state trajectories, 3 clips each of 'ok' and 'other'; ``ckpt_state/ok/krr/``:
      kernel ridge on them.
    """
    from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
    from smashg_torch.data.synthetic import write_builtin_dataset
    from smashg_torch.dynamics import GestureModel
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec, split_holdout

    base = tmp_path_factory.mktemp("small_krr")
    write_builtin_dataset(base / "hand", n_clips=3, seed=1)
    ds = load_dataset(base / "hand")
    train_idx, _ = split_holdout(ds, 1)
    model = fit_models(ds, ["ok"], "krr", spec=FeatureSpec(), train_idx=train_idx)["ok"]
    model.save(base / "ckpt" / "ok" / "krr")
    bad = GestureModel(model.dynamics, model.standardizer, "ok", {"rotation": "6d", "include_root": False}, dict(model.info))
    bad.save(base / "ckpt_6d" / "ok" / "krr")
    rng = np.random.default_rng(0)
    clips = [Clip(f"{label}{i}", label, np.ones(20, bool), states=np.cumsum(0.3 * rng.normal(size=(20, 4)), axis=0),
                  handedness="unknown") for label in ("ok", "other") for i in range(3)]
    save_dataset(Dataset(clips, ["ok", "other"]), base / "states")
    fit_models(load_dataset(base / "states"), ["ok"], "krr", spec=None)["ok"].save(base / "ckpt_state" / "ok" / "krr")
    return base


@pytest.fixture(scope="session")
def viewer_folder(tmp_path_factory):
    """A folder as ``python -m smashg_torch.view`` is pointed at: ``real/`` (the built-in
    generator's data, 2 clips per gesture, seed 3), ``checkpoints/ok/krr/`` (kernel ridge on the
    ok clips) and ``synthesis/ok/`` (2 syntheses of ok, 26 steps)."""
    from smashg_torch.data import load_dataset, save_dataset
    from smashg_torch.data.synthetic import write_builtin_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec
    from smashg_torch.synthesis import synthesize

    base = tmp_path_factory.mktemp("viewer") / "served"
    write_builtin_dataset(base / "real", n_clips=2, seed=3)
    ds = load_dataset(base / "real")
    model = fit_models(ds, ["ok"], "krr", spec=FeatureSpec())["ok"]
    model.save(base / "checkpoints" / "ok" / "krr")
    syn = synthesize(model, [c for c in ds.clips if c.label == "ok"], n=2, sigma=0.05, steps=26, seed=0)
    save_dataset(syn.to_dataset(fps=ds.clips[0].fps, model_name="krr"), base / "synthesis" / "ok")
    return base
