"""The pose server's command line (python -m smashg_torch.serve) in a subprocess: a bad option is
one error line and exit 2; a server started on an ephemeral port says where it listens, answers
health and frames, and exits 0 on SIGTERM."""
import os
import select
import subprocess
import sys

import cv2
import pytest
from conftest import FIXTURES, ROOT
from support.videos import moving_photo_frames

from smashg_torch.pose.remote import RemoteHands

PHOTO = FIXTURES / "handSrc.jpg"


@pytest.fixture(scope="module")
def frames():
    return moving_photo_frames(cv2.imread(str(PHOTO)), 8)[::2]


def test_command_line_server(frames):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    bad = subprocess.run([sys.executable, "-m", "smashg_torch.serve", "--workers", "0"], env=env, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "--workers must be a positive integer" in bad.stderr
    assert bad.stderr.strip().count("\n") == 0
    proc = subprocess.Popen([sys.executable, "-m", "smashg_torch.serve", "--port", "0", "--workers", "1", "--model", "lite",
                             "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        line = proc.stdout.readline() if ready else ""  # "listening on 127.0.0.1:PORT ..."
        assert line.startswith("listening on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() is not None else "")
        address = line.split()[2]
        with RemoteHands(address) as c:
            assert c.health()["model"] == "lite"
            assert c.estimate(frames[0]) is not None
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, proc.stderr.read()
