"""Bad command-line input to demo, ik, render, extract and serve: one ``error:`` line on
stderr, exit status 2, no traceback, no argparse usage block, nothing written, no hang."""
from pathlib import Path

import numpy as np
import pytest

from conftest import random_hand, run_main
from smashg_torch.data.dataset import Clip, save_clip
from smashg_torch.demo import main as demo_main
from smashg_torch.extract import main as extract_main
from support.videos import write_video
from smashg_torch.ik import main as ik_main
from smashg_torch.render import main as render_main
from smashg_torch.serve import main as serve_main

MAINS = {"demo": demo_main, "extract": extract_main, "ik": ik_main, "render": render_main, "serve": serve_main}

# (command, arguments; FILE is an existing plain file, CLIP a clip .npz, VIDEO a short video, DIR an
#  existing folder, T the test's folder), a piece of the expected message
CASES = [
    # argparse usage errors are one line too
    ("demo", ["--bogus"], "unrecognized arguments: --bogus"),
    ("demo", ["--steps", "many"], "invalid int value"),
    ("ik", ["CLIP"], "required: --out"),
    ("ik", ["CLIP", "--out", "T/P.npz", "--side", "up"], "invalid choice"),
    ("render", [], "required: input"),
    ("render", ["CLIP", "--out", "T/a.mp4", "--max-frames", "x"], "invalid int value"),
    ("extract", ["VIDEO"], "required: --out"),
    ("serve", ["--bogus"], "unrecognized arguments: --bogus"),
    # extract: --out
    ("extract", ["VIDEO", "--out", "FILE", "--overwrite"], "exists and is not a folder"),
    ("extract", ["VIDEO", "--out", "FILE"], "exists and is not a folder"),
    ("extract", ["VIDEO", "--out", "FILE/ds"], "is a file, not a folder"),
    ("extract", ["VIDEO", "--out", "FILE/a/b", "--overwrite"], "is a file, not a folder"),
    # ik: --out a folder or under a file, --iters out of range
    ("ik", ["CLIP", "--out", "DIR"], "is a folder"),
    ("ik", ["CLIP", "--out", "FILE/P.npz"], "is a file, not a folder"),
    ("ik", ["CLIP", "--out", "T/P.npz", "--iters", "1000000000"], "--iters must be >= 0 and <= 1000"),
    ("ik", ["CLIP", "--out", "T/P.npz", "--iters", "1001"], "<= 1000"),
    # render: outputs under an existing file
    ("render", ["CLIP", "--backend", "matplotlib", "--out", "FILE/a.mp4"], "--out"),
    ("render", ["CLIP", "--backend", "matplotlib", "--gif", "FILE/a.gif"], "--gif"),
    ("render", ["CLIP", "--backend", "matplotlib", "--frames", "FILE/frames"], "--frames"),
    ("render", ["CLIP", "--backend", "matplotlib", "--out", "FILE/sub/a.mp4", "--gif"], "is a file, not a folder"),
    # demo: every argument checked before any work or folder
    ("demo", ["--out", "FILE"], "exists and is not a folder"),
    ("demo", ["--out", "FILE/demo"], "is a file, not a folder"),
    ("demo", ["--gamma", "inf"], "--gamma must be a finite number > 0"),
    ("demo", ["--gamma", "0"], "--gamma"),
    ("demo", ["--alpha", "nan"], "--alpha"),
    ("demo", ["--sigma", "nan"], "--sigma must be a finite number >= 0"),
    ("demo", ["--sigma", "-1"], "--sigma"),
    ("demo", ["--seed", "-1"], "--seed must be in 0..4294967295"),
    ("demo", ["--steps", "1000000000"], "--steps must be in 1..10000"),
    ("demo", ["--steps", "0"], "--steps"),
    ("demo", ["--n-synth", "1000000"], "--n-synth must be in 1..1000"),
    ("demo", ["--holdout", "-1"], "--holdout"),
    ("demo", ["--data", "FILE"], "--data"),
    # serve: threads must be positive
    ("serve", ["--threads", "-1"], "--threads must be an integer in 1..1024"),
    ("serve", ["--threads", "0"], "--threads"),
    ("serve", ["--workers", "0"], "--workers must be a positive integer"),
    # outputs in a folder that cannot be written even by root (/sys: EPERM; os.access says yes)
    ("extract", ["VIDEO", "--out", "SYS/ds"], "not writable"),
    ("ik", ["CLIP", "--out", "SYS/P.npz"], "not writable"),
    ("render", ["CLIP", "--backend", "matplotlib", "--out", "SYS/a.mp4"], "not writable"),
    ("render", ["CLIP", "--backend", "matplotlib", "--gif", "SYS/a.gif"], "not writable"),
    ("render", ["CLIP", "--backend", "matplotlib", "--frames", "SYS/frames"], "not writable"),
    ("demo", ["--out", "SYS/demo"], "not writable"),
    # extract: numbers that were accepted
    ("extract", ["VIDEO", "--out", "T/ds", "--threads", "-1"], "--threads must be an integer >= 1"),
    ("extract", ["VIDEO", "--out", "T/ds", "--filter", "one-euro", "--beta", "inf"], "finite --min-cutoff > 0 and --beta >= 0"),
    # an image whose header declares 20000x20000 (a 1-bit PNG of that size is 48 kB and decodes to 2.5 GB)
    ("extract", ["HUGE", "--out", "T/ds", "--fps", "30"], "20000x20000 pixels, more than the 16777216 allowed"),
]
UNWRITABLE = Path("/sys")


@pytest.fixture
def inputs(tmp_path):
    src = tmp_path / "inputs"
    src.mkdir()
    (src / "afile").write_text("a plain file")
    (src / "adir").mkdir()
    kp = random_hand(np.random.default_rng(0), (6,))
    clip = save_clip(Clip(name="ok_000", label="ok", mask=np.ones(6, bool), keypoints=kp, fps=15.0, handedness="left"),
                     src / "clip.npz")
    video = write_video(src / "v.mp4", [np.zeros((32, 32, 3), np.uint8)] * 3)
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 1, 0, 0, 0, 0)  # 1-bit greyscale
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    (src / "huge.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))
    return {"FILE": src / "afile", "DIR": src / "adir", "CLIP": clip, "VIDEO": video, "SYS": UNWRITABLE,
            "HUGE": src / "huge.png"}


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _expand(arg, inputs, work):
    for key, value in inputs.items():
        if arg == key or arg.startswith(key + "/"):
            return str(value) + arg[len(key):]
    if arg.startswith("T/"):
        return str(work / arg[2:])
    return arg


@pytest.mark.parametrize("command, args, message", CASES, ids=[f"{c}:{' '.join(a)}" for c, a, _ in CASES])
def test_bad_input_is_one_error_line_exit_2_nothing_written(command, args, message, inputs, tmp_path, capsys, monkeypatch):
    from smashg_torch.cli import can_create_in

    if any(a.startswith("SYS/") for a in args) and (not UNWRITABLE.is_dir() or can_create_in(UNWRITABLE)):
        pytest.skip("needs a folder nobody can write to (Linux /sys)")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)  # demo's default --out / --data are relative: they must not appear here
    argv = [_expand(a, inputs, work) for a in args]
    if command == "demo":
        defaults = {"--out": str(work / "demo"), "--data": str(work / "data")}
        argv += [x for k, v in defaults.items() if k not in argv for x in (k, v)]
    before = _tree(tmp_path)
    code, out, err = run_main(MAINS[command], argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
    assert "usage:" not in err and "Traceback" not in err
    assert _tree(tmp_path) == before  # nothing written, no temporary left behind


def test_demo_error_after_the_progress_bar_starts_is_on_its_own_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(demo_main, ["--out", tmp_path / "demo", "--data", tmp_path / "data", "--render", "nope"], capsys)
    assert code == 2
    last = err.rstrip("\n").split("\n")[-1]
    assert last.startswith("error: --render: unknown gesture(s) nope"), repr(err[-300:])
    assert not (tmp_path / "demo").exists()


def test_export_usage_errors_are_one_line(capsys):
    from smashg_torch import export as ex

    code, out, err = run_main(ex.main, ["--rollout-steps", "many"], capsys)
    assert code == 2 and err.strip().count("\n") == 0 and err.startswith("error:") and "usage:" not in err
