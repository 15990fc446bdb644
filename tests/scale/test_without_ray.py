"""Without the extra: asking for Ray is one error line naming it (exit 2), and no module but
smashg_torch/scale/ imports ray, so every other command works without it."""
import re
import sys

import pytest
from conftest import ROOT

from smashg_torch import evaluate
from smashg_torch.cli import user_errors
from smashg_torch.config import compose, precheck
from smashg_torch.extract import main as extract_main


def evaluate_main(argv):
    """``python -m smashg_torch.evaluate ARGV`` in this process (Hydra's main reads sys.argv)."""
    precheck("evaluate", argv)
    user_errors(evaluate.run)(compose("evaluate", argv), echo=False)


@pytest.fixture
def no_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as without the extra


def test_extract_with_ray_but_no_ray_installed_is_one_line(no_ray, tmp_path, capsys):
    (tmp_path / "in" / "ok").mkdir(parents=True)
    (tmp_path / "in" / "ok" / "a.mp4").write_bytes(b"")
    with pytest.raises(SystemExit) as exc:
        extract_main([str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--ray", "local"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and 'pip install -e ".[ray]"' in err[0]
    assert not (tmp_path / "out").exists()


def test_evaluate_with_ray_but_no_ray_installed_is_one_line(no_ray, small_builtin, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate_main(["model=krr", f"data.path={small_builtin}", "data.generate=false", "ray=local", f"out={tmp_path / 'e'}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install -e ".[ray]"' in err[0]


def test_a_bad_ray_address_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        extract_main([str(tmp_path), "--out", str(tmp_path / "out"), "--ray", "nowhere"])
    assert exc.value.code == 2
    assert "local, auto, HOST:PORT" in capsys.readouterr().err


def test_only_the_scale_package_imports_ray():
    pattern = re.compile(r"^\s*(import ray\b|from ray\b)|import_module\(\s*['\"]ray['\"]", re.M)
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "smashg_torch").rglob("*.py")
                 if "scale" not in p.relative_to(ROOT / "smashg_torch").parts[:1] and pattern.search(p.read_text())]
    assert offenders == []
    assert pattern.search((ROOT / "smashg_torch" / "scale" / "__init__.py").read_text())  # the check sees an import


def test_serve_with_ray_but_no_ray_installed_is_one_line(no_ray, capsys):
    from smashg_torch.serve import main as serve_main

    with pytest.raises(SystemExit) as exc:
        serve_main(["--ray", "local", "--port", "0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install -e ".[ray]"' in err[0]
