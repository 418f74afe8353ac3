"""What the command line says: fast help, one-line errors that say what was expected, the
steps of a command, and the compile notice."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from flowodom import __version__, build_config, run
from flowodom.cli import main
from flowodom.cli.progress import Steps
from flowodom.errors import ConfigError
from flowodom.evaluate import variants
from flowodom.io import write_log_dir, write_trajectory
from test_evaluate_variants import biased_log


def test_help_and_a_mistyped_command_import_no_command() -> None:
    code = (
        "import sys\nfrom flowodom.cli import main\n"
        "for argv in (['--help'], ['evalute']):\n"
        "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
        "print([m for m in ('numpy', 'scipy', 'matplotlib', 'flowodom.sim') if m in sys.modules])"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.stdout.strip().splitlines()[-1] == "[]"
    assert "did you mean 'evaluate'?" in done.stderr


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"flowodom {__version__}"


def test_set_without_equals_says_the_form(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["run", "log", "-o", "t.csv", "--set", "motion.model", "holonomic"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1
    assert "KEY=VALUE" in err and "--set motion.model=VALUE" in err


def test_evaluate_with_swapped_arguments_names_the_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = biased_log()
    write_log_dir(log, tmp_path / "log")
    write_trajectory(run(log, build_config(log.meta)).trajectory, tmp_path / "traj.csv")
    args = ["evaluate", str(tmp_path / "log"), "--reference", str(tmp_path / "traj.csv")]
    assert main([*args, "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{tmp_path / 'log'}: is a directory" in err and "TRAJECTORY" in err
    assert "--reference" in err and not (tmp_path / "metrics.json").exists()


def test_compare_refuses_unknown_and_explains_unavailable_variants(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_log_dir(biased_log(), tmp_path / "log")
    base = ["compare", str(tmp_path / "log"), "-o", str(tmp_path)]
    with pytest.raises(SystemExit) as e:
        main([*base, "--only", "fulll"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "invalid choice: 'fulll'" in err and "'ins-attitude'" in err
    with pytest.raises(ConfigError, match="unknown variant 'fulll': the variants are full, ins"):
        variants.run_variants(biased_log(), build_config(), ("fulll",))
    assert main([*base, "--only", "wheels"]) == 2
    err = capsys.readouterr().err
    assert "wheels: the log has no wheel odometry" in err
    assert not (tmp_path / "compare.json").exists() and not (tmp_path / "compare.png").exists()


def test_steps_print_one_line_each_when_not_on_a_terminal() -> None:
    out = io.StringIO()
    with Steps(out) as steps:
        steps.begin("reading")
        steps.begin("dead reckoning")
    lines = out.getvalue().splitlines()
    assert [line.rsplit(":", 1)[0] for line in lines] == [
        "flowodom: reading",
        "flowodom: dead reckoning",
    ]
    assert all(line.endswith(" s") for line in lines)
