"""--help answers at once: no command imports torch, Lightning or scikit-learn before its
command line has been read. (Checked by what is imported, not by a clock: a busy machine must
not fail this, and an import that creeps back must.)"""
import subprocess
import sys

import pytest
from conftest import ROOT

COMMANDS = ["train", "evaluate", "rollout", "compare", "sequence", "demo", "live", "ik", "export", "extract", "serve", "view",
            "render"]
HEAVY = ("torch", "lightning", "sklearn", "gpytorch", "torchdiffeq", "matplotlib", "onnxruntime")

PROBE = """
import runpy, sys
sys.argv = [{name!r}, "--help"]
try:
    runpy.run_module("smashg_torch.{name}", run_name="__main__")
except SystemExit:
    pass
print("HEAVY:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize("name", COMMANDS)
def test_help_imports_nothing_heavy(name):
    r = subprocess.run([sys.executable, "-c", PROBE.format(name=name, heavy=HEAVY)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    out = r.stdout.lower()
    assert "usage" in out or f"python -m smashg_torch.{name} [" in out or "powered by hydra" in out, r.stdout[:300]
    heavy = r.stdout.rsplit("HEAVY:", 1)[1].strip()
    assert heavy == "", f"python -m smashg_torch.{name} --help imports {heavy}"


@pytest.mark.parametrize("name", ["train", "evaluate"])
def test_the_fast_hydra_help_is_hydras_own(name):
    """train and evaluate answer --help themselves (one compose instead of Hydra's two): the text
    is the one Hydra's own --help prints."""
    probe = f"""
import runpy, sys
import smashg_torch.config as config
config.answered_help = lambda name, argv: False  # Hydra's own --help
sys.argv = ["smashg_torch.{name}", "--help"]
try:
    runpy.run_module("smashg_torch.{name}", run_name="__main__")
except SystemExit:
    pass
"""
    hydra = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    ours = subprocess.run([sys.executable, "-m", f"smashg_torch.{name}", "--help"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert hydra.returncode == 0 and ours.returncode == 0, hydra.stderr + ours.stderr
    assert "== Config ==" in ours.stdout and ours.stdout == hydra.stdout
