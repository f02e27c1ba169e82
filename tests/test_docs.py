"""The README's commands and code are the ones that CI runs and that work."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from limbmodel.io.demo import demo_trial_path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_quick_start_is_what_ci_runs():
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = [line for line in _blocks("bash")[0].splitlines() if line.strip()] if quick else []
    assert len(commands) == 2, "the Quick start has exactly two commands"
    assert all(c in quick for c in commands)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for command in commands:
        assert command in ci, f"CI does not run the README command: {command}"


def test_python_api_snippet_runs(tmp_path, monkeypatch):
    (code,) = _blocks("python")
    monkeypatch.chdir(tmp_path)
    shutil.copy(demo_trial_path(), tmp_path / "trial.csv")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["motion"].ok.all()
    assert sorted(namespace["result"].multi) == [1.0, 1.5, 2.0]


@pytest.mark.parametrize("column", ["theta11_deg", "hD_mm", "closure_residual", "cond", "singular", "objective"])
def test_readme_names_output_columns(column):
    assert f"{column}" in README


def test_ruff_lint_and_format_are_clean():
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (it is in the [test] extra)")
    for args in (["check", "."], ["format", "--check", "."]):
        run = subprocess.run([ruff, *args], cwd=ROOT, capture_output=True, text=True)
        assert run.returncode == 0, f"ruff {' '.join(args)}:\n{run.stdout}{run.stderr}"


def test_package_entry_point_runs():
    run = subprocess.run([sys.executable, "-m", "limbmodel", "--help"], capture_output=True, text=True)
    assert run.returncode == 0 and "analyze" in run.stdout and "demo" in run.stdout


def test_public_names_resolve_lazily():
    import limbmodel

    assert sorted(limbmodel.__all__) == sorted(limbmodel._EXPORTS)
    for name in limbmodel.__all__:
        assert getattr(limbmodel, name) is not None
    with pytest.raises(AttributeError):
        limbmodel.no_such_name  # noqa: B018


def test_cli_starts_without_pinocchio():
    code = "import sys, limbmodel.cli; sys.exit(int('pinocchio' in sys.modules or 'numpy' in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_reading_and_writing_files_does_not_import_pinocchio_or_scipy():
    """Checking a trial and writing result files stay light: the io layer imports neither."""
    code = (
        "import sys, limbmodel\n"
        "from limbmodel.io.trial import read_trial\n"
        "import limbmodel.io.writers, limbmodel.io.files, limbmodel.io.atomic\n"
        "read_trial(limbmodel.demo_trial_path())\n"
        "heavy = [m for m in ('pinocchio', 'scipy', 'proxsuite') if m in sys.modules]\n"
        "sys.exit(', '.join(heavy) or None)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, f"imported: {res.stderr.strip()}"


def _section(title: str) -> str:
    return README.split(f"## {title}", 1)[1].split("\n## ", 1)[0]


def test_readme_status_table_lists_exactly_the_status_members():
    from limbmodel.status import Status

    rows = re.findall(r"^\| `([a-z_]+)` \|", _section("Inputs and outputs"), flags=re.M)
    table = [r for r in rows if not r.endswith(("_s", "_mm", "_N", "_Nm", "_deg"))]  # the trial table's columns
    assert sorted(table) == sorted(s.value for s in Status)
    assert len(table) == len(set(table))


def _cli_exit_codes() -> set[int]:
    from limbmodel import cli

    codes = {cli.EXIT_OK, cli.EXIT_FRAMES_FAILED, cli.EXIT_BAD_INPUT, cli.EXIT_OUTPUT_FAILED, cli.EXIT_INTERNAL_ERROR}
    return codes | {128 + int(s) for s in cli.HANDLED_SIGNALS}


def test_readme_exit_codes_are_exactly_the_clis():
    paragraph = _section("Command line").split("Exit codes:", 1)[1].split("\n\n", 1)[0]
    assert {int(c) for c in re.findall(r"\*\*(\d+)\*\*", paragraph)} == _cli_exit_codes()


def test_help_exit_codes_are_exactly_the_clis():
    from limbmodel.cli import EXIT_CODES_HELP

    listed = re.findall(r"(?:^ |; |, | or )(\d+) ", EXIT_CODES_HELP.split("Exit codes:", 1)[1])
    assert {int(c) for c in listed} == _cli_exit_codes()


def test_readme_documents_the_options_a_new_user_needs():
    for text in ("--load-scale 1,1.5,2", "--report", "--forces", "--fps", "--version", "--quiet", "_k{K}",
                 "demo_trial_path()", "limbmodel/data/paper_like_trial.csv", "synthetic", "jupyter lab notebooks/",
                 "pip install jupyterlab", "python -m venv .venv && . .venv/bin/activate", "PEP 668",
                 "docs/conventions.md", "to_dataframe()", "write_results", "pip install\npandas"):  # fmt: skip
        assert text in README, text
    assert "MODEL_SPEC" not in README  # the contract users read is docs/conventions.md
    assert (ROOT / "docs" / "conventions.md").is_file()


def test_citation_cff_names_the_package_version():
    """CITATION.cff's software version follows limbmodel.__version__ (the one version string)."""
    import limbmodel

    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^version: (\S+)$", cff, flags=re.M).group(1) == limbmodel.__version__
