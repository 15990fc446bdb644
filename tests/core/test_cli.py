"""smashg_torch.cli: the one entry for an interrupt (exit 130) and the output-folder check."""
import os

import pytest

from smashg_torch.cli import check_output_folder, run_command
from smashg_torch.errors import ConfigError


def test_run_command_turns_an_interrupt_into_one_line_and_status_130(capsys):
    def interrupted():
        raise KeyboardInterrupt  # e.g. raised again by dynamics.lightning after Lightning caught Ctrl+C

    with pytest.raises(SystemExit) as info:
        run_command(interrupted)
    assert info.value.code == 130 and capsys.readouterr().err == "error: interrupted\n"
    with pytest.raises(SystemExit) as info:
        run_command(lambda: None)
    assert info.value.code == 0 and capsys.readouterr().err == ""


def test_check_output_folder(tmp_path):
    assert check_output_folder(tmp_path / "new" / "out", "out") == tmp_path / "new" / "out"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="out=.*file: is an existing file, not a folder"):
        check_output_folder(tmp_path / "file", "out")
    with pytest.raises(ConfigError, match="cannot be made, .*file is a file"):
        check_output_folder(tmp_path / "file" / "sub", "out")
    with pytest.raises(ConfigError, match="out must be a folder path"):
        check_output_folder(" ", "out")
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ConfigError, match="cannot be written"):
            check_output_folder(locked / "out", "out")
