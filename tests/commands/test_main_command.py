"""``python -m smashg_torch``: the command list, --version, and forwarding to a command."""
import subprocess
import sys

from conftest import ROOT

from smashg_torch import __version__
from smashg_torch.__main__ import COMMANDS, main


def run(*args):
    return subprocess.run([sys.executable, "-m", "smashg_torch", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_listing_has_one_line_per_command_in_pipeline_order(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    lines = [line.split()[0] for line in out.splitlines() if line.startswith("  ")]
    assert lines == [name for name, _ in COMMANDS]
    assert lines.index("extract") < lines.index("train") < lines.index("rollout") < lines.index("render")


def test_version_and_unknown_command():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"smashg-torch {__version__}"
    r = run("bogus")
    assert r.returncode == 2 and r.stderr.startswith("error: unknown command 'bogus'") and "Traceback" not in r.stderr


def test_a_command_is_forwarded_with_its_arguments():
    r = run("rollout", "--help")
    assert r.returncode == 0 and "--solver" in r.stdout and "--delta" in r.stdout
    r = run("rollout", "--delta", "-1")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error:")
