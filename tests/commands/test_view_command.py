"""``python -m smashg_torch.view``: the address line, serving, stopping, and bad input."""
import json
import signal
import socket
import subprocess
import sys
import urllib.request

from conftest import ROOT, run_main

from smashg_torch.view import main


def test_it_prints_the_address_serves_the_clips_and_stops_on_ctrl_c(viewer_folder):
    p = subprocess.Popen([sys.executable, "-m", "smashg_torch.view", str(viewer_folder), "--port", "0", "--no-cache"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [p.stdout.readline() for _ in range(3)]
        # the folder has a model of ok only: the other gestures get the shipped default model, in one line
        assert lines[0].startswith("using the shipped eflow checkpoints of 5 gestures (paper, scissors, thumbs_up, call_me"), lines
        assert "clips (12 real, 2 synthesised)" in lines[1], lines
        assert lines[2].startswith("open http://127.0.0.1:") and lines[2].rstrip().endswith("/ in a browser (Ctrl+C to stop)")
        url = lines[2].split()[1]
        info = json.loads(urllib.request.urlopen(url + "api/info", timeout=30).read())
        assert info["clips"] == 14 and info["models"]["ok"] == "ok/krr"
        assert {g: m for g, m in info["models"].items() if g != "ok"} == {
            g: f"{g}/eflow" for g in ("paper", "scissors", "thumbs_up", "call_me", "lets_drink")}
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "stopped" in out and "Traceback" not in err
    assert not list(viewer_folder.rglob(".*.viewer.npz"))  # --no-cache wrote nothing


def test_bad_input_is_one_error_line(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = {
        "missing folder": ([str(tmp_path / "nope")], "not a folder"),
        "no clips": ([str(empty)], "no hand clips found"),
        "bad port": ([str(empty), "--port", "70000"], "--port must be 0..65535"),
        "bad hand": ([str(empty), "--hand", "robot"], "invalid choice"),
    }
    for name, (argv, message) in cases.items():
        code, out, err = run_main(main, argv, capsys)
        assert code == 2 and err.count("\n") == 1 and err.startswith("error:") and message in err, (name, err)


def test_a_port_in_use_is_one_error_line(viewer_folder, capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        code, out, err = run_main(main, [str(viewer_folder / "real"), "--port", str(port)], capsys)
    finally:
        busy.close()
    assert code == 2 and f"cannot listen on 127.0.0.1:{port}" in err and err.count("\n") == 1
