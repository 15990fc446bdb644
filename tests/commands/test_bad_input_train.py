"""Bad input to train, evaluate, the dataset reader and the checkpoint reader: one 'error:' line,
exit 2 (one SmashgError naming the file for the readers), and nothing written."""
import json

import numpy as np
import pytest

from smashg_torch import evaluate, rollout, train
from smashg_torch.cli import user_errors
from smashg_torch.config import compose, precheck
from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.dynamics import load_model
from smashg_torch.errors import SmashgError

from conftest import ROOT, run_main


def state_data(root, labels=("ok", "paper"), n=3, T=12, D=2):
    rng = np.random.default_rng(0)
    clips = [Clip(f"{g}_{i:03d}", g, np.ones(T, bool), states=np.cumsum(0.3 * rng.normal(size=(T, D)), axis=0),
                  handedness="unknown") for g in labels for i in range(n)]
    return save_dataset(Dataset(clips, list(labels)), root)


def files_under(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def in_process(command, module):
    def main(argv):
        precheck(command, argv)
        user_errors(module.run)(compose(command, argv))

    return main


def one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture
def data(tmp_path):
    return state_data(tmp_path / "d")


# -------------------------------------------------------------------------- train and evaluate

TRAIN_CASES = [
    (["model=krr", "model.params.alpha=inf"], "alpha must be positive (a finite number > 0)"),
    (["model=krr", "model.params.gamma=nan"], "gamma must be positive (a finite number > 0)"),
    (["model=node", "trainer.lr=nan"], "trainer.lr must be a finite number > 0"),
    (["model=node", "trainer.lr=-1"], "trainer.lr must be a finite number > 0"),
    (["model=node", "trainer.max_epochs=0"], "trainer.max_epochs must be an integer >= 1"),
    (["model=node", "trainer.batch_size=0"], "trainer.batch_size must be an integer >= 1"),
    (["model=node", "trainer.weight_decay=inf"], "trainer.weight_decay must be a finite number >= 0"),
    (["model=node", "trainer.accelerator=tpu"], "trainer.accelerator must be one of"),
    (["model=rff", "model.params.n_features=1000000000"], "n_features must be an integer >= 1 and <= 100000"),
    (["checkpoint_dir=FILE"], "is an existing file"),
    (["checkpoint_dir=FILE/sub/ck"], "is a file"),
    (["checkpoint_dir=/sys/smashg-ck"], "cannot be written"),  # EPERM even for root; os.access says yes
]


def assert_refused_and_nothing_written(command, module, base, out_key, args, message, tmp_path, monkeypatch, capsys):
    """Run ``command`` in-process in ``tmp_path`` (``FILE`` in ``args`` is an existing file there,
    ``out_key`` defaults to a folder in it): exit 2, one error line with ``message``, no file made."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("not a folder")
    args = [a.replace("FILE", str(tmp_path / "FILE")) for a in args]
    if not any(a.startswith(f"{out_key}=") for a in args):
        args.append(f"{out_key}={tmp_path / 'out'}")
    before = files_under(tmp_path)
    code, out, err = run_main(in_process(command, module), [*base, *args], capsys)
    assert code == 2 and message in one_error_line(err), err
    assert files_under(tmp_path) == before


@pytest.mark.parametrize("args,message", TRAIN_CASES)
def test_train_bad_input_is_one_line_exit_2_nothing_written(data, tmp_path, monkeypatch, capsys, args, message):
    assert_refused_and_nothing_written("train", train, ["gesture=all", f"data.path={data}", "data.generate=false"],
                                       "checkpoint_dir", args, message, tmp_path, monkeypatch, capsys)


EVALUATE_CASES = [
    (["k=1000000000"], "k (the multi-step horizon) must be an integer >= 1 and <= 1000"),
    (["k=0"], "must be an integer >= 1 and <= 1000"),
    (["out=FILE"], "is an existing file"),
    (["out=FILE/sub/out"], "is a file"),
    (["out=/sys/smashg-out"], "cannot be written"),
    (["trainer.lr=nan"], "trainer.lr must be a finite number > 0"),
    (["model=krr", "model.params.alpha=inf"], "alpha must be positive (a finite number > 0)"),
]


@pytest.mark.parametrize("args,message", EVALUATE_CASES)
def test_evaluate_bad_input_is_one_line_exit_2_nothing_written(data, tmp_path, monkeypatch, capsys, args, message):
    assert_refused_and_nothing_written("evaluate", evaluate, [f"data.path={data}", "data.generate=false", "folds=2"],
                                       "out", args, message, tmp_path, monkeypatch, capsys)


# -------------------------------------------------------------------------- datasets

def _manifest(root, change):
    path = root / "dataset.json"
    m = json.loads(path.read_text())
    path.write_text(json.dumps(change(m)))


def _clip_meta(root, **changes):
    path = root / "ok" / "ok_000.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta.update(changes)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)


DATASET_CASES = {
    "manifest is a list": (lambda r: (r / "dataset.json").write_text("[1, 2]"), "dataset.json: must hold a JSON object"),
    "file is 5": (lambda r: _manifest(r, lambda m: {**m, "clips": [{**m["clips"][0], "file": 5}]}), "clip file 5 must be"),
    "file is null": (lambda r: _manifest(r, lambda m: {**m, "clips": [{**m["clips"][0], "file": None}]}), "clip file None must be"),
    "manifest not UTF-8": (lambda r: (r / "dataset.json").write_bytes(b'{"format": "\xff\xfe"}'), "dataset.json: not UTF-8"),
    "fps is abc": (lambda r: _clip_meta(r, fps="abc"), "ok_000.npz: meta 'fps' must be a number, got 'abc'"),
    "fps is [1]": (lambda r: _clip_meta(r, fps=[1]), "ok_000.npz: meta 'fps' must be a number, got [1]"),
}


@pytest.mark.parametrize("case", list(DATASET_CASES))
def test_a_malformed_dataset_is_one_clear_error(data, tmp_path, monkeypatch, capsys, case):
    tamper, message = DATASET_CASES[case]
    tamper(data)
    with pytest.raises(SmashgError) as info:
        load_dataset(data)
    assert message in str(info.value)
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(in_process("train", train), ["gesture=all", f"data.path={data}", "data.generate=false",
                                                           f"checkpoint_dir={tmp_path / 'ck'}"], capsys)
    assert code == 2 and message in one_error_line(err) and not (tmp_path / "ck").exists()


# -------------------------------------------------------------------------- checkpoints

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A trained krr checkpoint folder (ck/ok/krr) and its dataset; copied per test."""
    base = tmp_path_factory.mktemp("ck")
    data = state_data(base / "d")
    cfg = compose("train", ["model=krr", "gesture=ok", f"data.path={data}", "data.generate=false", f"checkpoint_dir={base / 'ck'}"])
    train.run(cfg)
    return base


def _json(change):
    def tamper(folder):
        path = folder / "model.json"
        path.write_text(json.dumps(change(json.loads(path.read_text()))))
    return tamper


def _npz(change):
    def tamper(folder):
        path = folder / "model.npz"
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        change(arrays)
        np.savez(path, **arrays)
    return tamper


def _nan(arrays):
    arrays["dyn.dual_coef"] = arrays["dyn.dual_coef"].copy()
    arrays["dyn.dual_coef"][0, 0] = np.nan


CHECKPOINT_CASES = {
    "json is a list": (_json(lambda m: [m]), "model.json: not a smashg dynamics checkpoint"),
    "no model key": (_json(lambda m: {k: v for k, v in m.items() if k != "model"}), "model.json: 'model' is missing"),
    "unknown model": (_json(lambda m: {**m, "model": "nope"}), "model.json: unknown model 'nope'"),
    "params a list": (_json(lambda m: {**m, "params": [1]}), "model.json: 'params' is missing or not"),
    "unknown param": (_json(lambda m: {**m, "params": {**m["params"], "bogus": 1}}), "model.json: bad model parameters"),
    "gamma a string": (_json(lambda m: {**m, "params": {**m["params"], "gamma": "x"}}), "model.json: bad model parameters"),
    "missing dyn array": (_npz(lambda a: a.pop("dyn.X_fit")), "model.npz: array 'dyn.X_fit' is missing"),
    "missing std array": (_npz(lambda a: a.pop("std.mean")), "model.npz: array 'std.mean' is missing"),
    "3-D dyn array": (_npz(lambda a: a.update({"dyn.X_fit": a["dyn.X_fit"][..., None]})), "model.npz: the model arrays do not fit"),
    "3-D std array": (_npz(lambda a: a.update({"std.mean": a["std.mean"][:, None, None]})), "model.npz: the standardiser arrays"),
    "NaN weights": (_npz(_nan), "model.npz: array 'dyn.dual_coef' holds NaN"),
}


@pytest.mark.parametrize("case", list(CHECKPOINT_CASES))
def test_a_tampered_checkpoint_is_refused_at_load_and_by_rollout(checkpoint, tmp_path, capsys, case):
    import shutil

    tamper, message = CHECKPOINT_CASES[case]
    shutil.copytree(checkpoint / "ck", tmp_path / "ck")
    folder = tmp_path / "ck" / "ok" / "krr"
    load_model(folder)  # untampered: loads
    tamper(folder)
    with pytest.raises(SmashgError) as info:
        load_model(folder)
    assert message in str(info.value) and str(folder) in str(info.value)
    out = tmp_path / "out"
    code, _, err = run_main(rollout.main, ["--model", "krr", "--gesture", "ok", "--checkpoints", tmp_path / "ck", "--data", checkpoint / "d",
                                           "--no-plot", "--out", out], capsys)
    assert code == 2 and message in one_error_line(err) and not out.exists()


# -------------------------------------------------------------------------- the real command lines

@pytest.mark.parametrize("module,args,message", [
    ("train", ["gesture=all", "model=node", "trainer.lr=nan"], "trainer.lr must be a finite number > 0"),
    ("evaluate", ["k=1000000000"], "must be an integer >= 1 and <= 1000"),
])
def test_command_line_bad_input_exits_2_with_one_line(data, tmp_path, module, args, message):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    work = tmp_path / "work"
    work.mkdir()
    r = subprocess.run([sys.executable, "-m", f"smashg_torch.{module}", f"data.path={data}", "data.generate=false",
                        f"checkpoint_dir={work / 'ck'}" if module == "train" else f"out={work / 'out'}", *args],
                       cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and message in one_error_line(r.stderr), r.stderr
    assert files_under(work) == []
