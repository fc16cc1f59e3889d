"""The ``butterfly-edu`` command line and the ``./course`` front door."""
from __future__ import annotations

import math
import subprocess
import sys
import types
from pathlib import Path

import pytest

import butterfly_edu
from butterfly_edu import cli

ROOT = Path(__file__).resolve().parent.parent


def test_info_lists_presets_and_rolling_radius(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    assert butterfly_edu.__version__ in out.splitlines()[0]
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.strip()}
    assert "icra2015" in rows and "ntnu2021" in rows
    # The rolling radius of the two-edge contact, R = sqrt(R_b^2 - r_f^2), in mm.
    assert round(math.sqrt(16.55**2 - 12.5**2), 2) == 10.85
    icra = rows["icra2015"]
    assert icra[1:4] == ["16.55", "12.50", "10.85"]
    assert rows["ntnu2021"][1:4] == ["16.60", "13.50", f"{math.sqrt(16.6**2 - 13.5**2):.2f}"]
    header = out.splitlines()[2]
    for column in ("R_b", "r_f", "R [mm]", "m [g]", "J_b", "J_f", "mu_eff", "u_max"):
        assert column in header


@pytest.mark.parametrize("argv", [["frobnicate"], ["--no-such-option"], ["lab", "--port", "x"]])
def test_unknown_command_prints_help_and_returns_2(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "usage:" in err and "error:" in err
    assert "Traceback" not in err


def test_no_command_prints_help_and_returns_2(capsys):
    assert cli.main([]) == 2
    assert "info" in capsys.readouterr().err


def test_help_and_version_return_0(capsys):
    assert cli.main(["--help"]) == 0
    assert "lab" in capsys.readouterr().out
    assert cli.main(["--version"]) == 0
    assert butterfly_edu.__version__ in capsys.readouterr().out


def test_lab_without_lectures_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "find_repo_root", lambda: tmp_path)
    monkeypatch.setattr(cli.os, "execv", lambda *a: pytest.fail("must not exec without lectures/"))
    assert cli.main(["lab", "--no-browser"]) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "lectures" in lines[0] and str(tmp_path) in lines[0]
    assert "Traceback" not in err


def test_lab_runs_jupyter_lab_in_the_workspace(tmp_path, monkeypatch):
    (tmp_path / "lectures").mkdir()
    (tmp_path / "lectures" / "01_a.md").write_text("# a\n")
    monkeypatch.delenv("BUTTERFLY_EDU_WORKSPACE", raising=False)
    monkeypatch.setattr(cli, "find_repo_root", lambda: tmp_path)
    monkeypatch.setattr(cli.shutil, "which", lambda name: "/usr/bin/jupyter")
    calls = []
    monkeypatch.setattr(cli.os, "chdir", lambda path: calls.append(("chdir", Path(path))))
    monkeypatch.setattr(cli.os, "execve", lambda exe, argv, env: calls.append(("execve", exe, argv, env)))
    assert cli.main(["lab", "--port", "8899", "--no-browser"]) == 0
    workspace = (tmp_path / "workspace").resolve()
    assert calls[0] == ("chdir", workspace)
    assert (workspace / "lectures" / "01_a.md").read_text() == "# a\n"     # synced before the lab starts
    _, exe, argv, env = calls[1]
    assert Path(exe).name == "jupyter" and argv[0] == exe and argv[1] == "lab"
    assert "--port=8899" in argv and "--no-browser" in argv
    assert f"--ServerApp.root_dir={workspace}" in argv
    assert "--MappingKernelManager.default_kernel_name=butterfly-edu" in argv
    assert env["JUPYTER_CONFIG_PATH"].split(":")[0] == str(workspace / ".jupyter")


def test_lab_dry_run(tmp_path, monkeypatch, capsys):
    (tmp_path / "lectures").mkdir()
    monkeypatch.setattr(cli, "find_repo_root", lambda: tmp_path)
    monkeypatch.setattr(cli.shutil, "which", lambda name: "/usr/bin/jupyter")
    assert cli.main(["lab", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert " lab " in out and "--no-browser" not in out


def test_lab_rejects_bad_port(tmp_path, monkeypatch, capsys):
    (tmp_path / "lectures").mkdir()
    monkeypatch.setattr(cli, "find_repo_root", lambda: tmp_path)
    assert cli.main(["lab", "--port", "70000"]) == 1
    assert "--port" in capsys.readouterr().err


def test_repo_root_of_a_checkout_is_the_package_parent():
    assert cli.find_repo_root() == ROOT
    assert (cli.find_repo_root() / "butterfly_edu" / "cli.py").is_file()


def test_registered_command_group_gets_its_arguments(monkeypatch, capsys):
    seen = []
    module = types.ModuleType("fake_grade_cli")
    module.main = lambda argv: seen.append(argv) or 3
    monkeypatch.setitem(sys.modules, "fake_grade_cli", module)
    monkeypatch.setitem(cli.COMMAND_MODULES, "grade", "fake_grade_cli")
    assert cli.main(["grade", "autograde", "--help"]) == 3
    assert seen == [["autograde", "--help"]]
    assert cli.main(["--help"]) == 0
    assert "grade" in capsys.readouterr().out


def test_unimportable_command_group_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMAND_MODULES, "rig", "butterfly_edu.no_such_module_xyz")
    assert cli.main(["rig", "status"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "rig" in err and "Traceback" not in err


def test_builtin_commands_cannot_be_shadowed():
    with pytest.raises(ValueError):
        cli.register_command("info", "somewhere")


def test_console_script_is_declared():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["scripts"]["butterfly-edu"] == "butterfly_edu.cli:main"


def test_python_dash_m_runs_the_cli():
    result = subprocess.run(
        [sys.executable, "-m", "butterfly_edu.cli", "info"], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "icra2015" in result.stdout


@pytest.mark.parametrize("argv", [[], ["bogus"]])
def test_course_script_prints_usage(argv):
    result = subprocess.run(
        ["bash", str(ROOT / "course"), *argv], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL
    )
    assert result.returncode == 2
    assert "usage: ./course" in result.stderr
    assert "lab" in result.stderr and "test" in result.stderr
