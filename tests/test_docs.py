"""The documentation: README's commands and code are what CI runs and they work; the generated tables are the code's.

The tables of the MkDocs site (statuses, command-line reference, result columns) are made at build time by
``docs/_hooks/tables.py`` from the installed package; these tests check them against what the package does.
"""

from __future__ import annotations

import csv
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from limbmodel.io.demo import demo_trial_path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
DOCS = ROOT / "docs"


def _load_hook(name: str):
    spec = importlib.util.spec_from_file_location(f"limbmodel_docs_{name}", DOCS / "_hooks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tables = _load_hook("tables")


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def _limbmodel(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limbmodel", *args], capture_output=True, text=True, **kwargs)


# --- README -------------------------------------------------------------------------------------------------


def test_quick_start_is_what_ci_runs():
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = [line for line in _blocks(quick, "bash")[0].splitlines() if line.strip()]
    assert len(commands) == 2, "the Quick start has exactly two commands"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for command in commands:
        assert command in ci, f"CI does not run the README command: {command}"


def test_ci_lints_and_builds_the_documentation():
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert "ruff check ." in ci
    assert any(line.endswith("mkdocs build --strict") for line in ci)


@pytest.mark.parametrize("page", ["README.md", "docs/guide/python.md"])
def test_python_example_runs(page, tmp_path, monkeypatch):
    (code,) = _blocks((ROOT / page).read_text(), "python")
    monkeypatch.chdir(tmp_path)
    shutil.copy(demo_trial_path(), tmp_path / "trial.csv")
    namespace: dict = {}
    exec(compile(code, page, "exec"), namespace)
    assert namespace["motion"].ok.all()
    assert sorted(namespace["result"].multi) == [1.0, 1.5, 2.0]
    assert (tmp_path / "results" / "displacement.csv").is_file()


def test_readme_links_point_to_files_that_exist():
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    local = [t for t in targets if not re.match(r"[a-z]+://", t)]
    assert local, "the README links into the docs"
    for target in local:
        assert (ROOT / target).exists(), target


def test_readme_fits_on_a_page():
    assert len(README.splitlines()) <= 120


def test_section_references_in_the_code_name_existing_headings():
    """Every 'docs/PAGE.md, "Heading"' in the package, kernel, tests and benchmarks names an existing heading."""
    reference = re.compile(r'(docs/[A-Za-z0-9_/.-]+\.md)(?:,? \(?"([^"]+)")?')
    found = 0
    for folder in ("limbmodel", "cpp", "tests", "benchmarks"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix not in (".py", ".hpp", ".cpp") or path.name == "test_docs.py":
                continue
            for page, heading in reference.findall(path.read_text(encoding="utf-8")):
                assert (ROOT / page).is_file(), f"{path.name}: {page}"
                if heading:
                    found += 1
                    headings = re.findall(r"^#+ (.+)$", (ROOT / page).read_text(), flags=re.M)
                    assert any(h.startswith(heading) for h in headings), f"{path.name}: {page}, {heading!r}"
    assert found > 10


# --- the generated tables -----------------------------------------------------------------------------------


def test_every_marker_in_the_docs_is_one_the_hook_replaces():
    """A misspelt marker would stay an invisible HTML comment: every comment line naming a table must be valid."""
    for page in DOCS.rglob("*.md"):
        for marker in re.findall(r"^<!-- *(?:status|cli|columns?)\b.*-->$", page.read_text(), flags=re.M):
            assert tables.MARKER.fullmatch(marker), f"{page}: {marker}"
            rendered = tables.on_page_markdown(marker, None, None, None)
            assert rendered != marker and "<!--" not in rendered


def test_status_table_is_exactly_the_status_members():
    from limbmodel.status import STATUS_MEANINGS, Status

    rows = re.findall(r"^\| `([a-z_]+)` \| (.*) \|$", tables.status_table(), flags=re.M)
    assert [value for value, _ in rows] == [s.value for s in Status]
    assert [meaning for _, meaning in rows] == [STATUS_MEANINGS[s] for s in Status]


def test_cli_reference_is_the_help_each_command_prints():
    env = {**os.environ, "COLUMNS": str(tables.HELP_WIDTH)}
    commands = tables.cli_commands()
    bad = _limbmodel("no-such-command", env=env)
    assert bad.returncode == 2
    choices = bad.stderr.split("choose from", 1)[1].strip().rstrip(")").split(",")
    accepted = [c.strip().strip("'") for c in choices]  # quoted or not, as the Python version prints them
    assert commands == accepted, "the reference documents exactly the commands the CLI accepts"
    reference = tables.cli_reference()
    for command in ["", *commands]:
        printed = _limbmodel(*([command] if command else []), "--help", env=env)
        assert printed.returncode == 0
        assert printed.stdout == tables.cli_help(*([command] if command else []))
        assert printed.stdout.rstrip() in reference


def test_help_exit_codes_are_exactly_the_clis():
    from limbmodel import cli

    listed = re.findall(r"(?:^ |; |, | or )(\d+) ", cli.EXIT_CODES_HELP.split("Exit codes:", 1)[1])
    codes = {cli.EXIT_OK, cli.EXIT_FRAMES_FAILED, cli.EXIT_BAD_INPUT, cli.EXIT_OUTPUT_FAILED, cli.EXIT_INTERNAL_ERROR}
    assert {int(c) for c in listed} == codes | {128 + int(s) for s in cli.HANDLED_SIGNALS}


@pytest.fixture(scope="module")
def written_headers(tmp_path_factory) -> dict[str, list[str]]:
    """Header of every result file `limbmodel analyze --dynamics` writes for a short trial."""
    tmp = tmp_path_factory.mktemp("columns")
    lines = Path(demo_trial_path()).read_text().splitlines()[:30]
    (tmp / "trial.csv").write_text("\n".join(lines) + "\n")
    run = _limbmodel("analyze", str(tmp / "trial.csv"), "--out", str(tmp / "out"), "--dynamics", "--quiet")
    assert run.returncode == 0, run.stderr
    return {p.stem: next(csv.reader(p.open())) for p in (tmp / "out").glob("*.csv")}


def test_column_tables_are_the_written_files_columns(written_headers):
    schema = tables.result_columns()
    assert sorted(schema) == sorted(written_headers)
    for stem, columns in schema.items():
        assert [name for name, _ in columns] == written_headers[stem], stem


def test_column_tables_describe_every_column_in_order(written_headers):
    for stem, header in written_headers.items():
        table = tables.column_table(stem)
        assert f"{len(header)} columns" in table
        cells = re.findall(r"^\| (.*?) \|", table, flags=re.M)[1:]  # after the header
        shown = [re.findall(r"`([^`]+)`", cell) for cell in cells]
        # Each row names its columns, or the first and last of a run of consecutive ones.
        position = 0
        for names in shown:
            assert header[position] == names[0], (stem, names)
            position = header.index(names[-1], position) + 1
        assert position == len(header), stem
    with pytest.raises(KeyError, match="not described"):
        tables.describe_column("no_such_column")


def test_docstring_roles_render_as_code():
    roles = _load_hook("roles")
    html = "see :func:<code>~limbmodel.physics.rates.solve_rates</code> and :class:<code>limbmodel.Trial</code>"
    expected = "see <code>solve_rates</code> and <code>limbmodel.Trial</code>"
    assert roles.on_page_content(html, None, None, None) == expected


def test_mkdocs_hooks_are_the_ones_tested_here():
    config = (ROOT / "mkdocs.yml").read_text()
    hooks = re.findall(r"^  - (docs/_hooks/\S+)$", config, flags=re.M)
    assert sorted(hooks) == ["docs/_hooks/roles.py", "docs/_hooks/tables.py"]


# --- the package as documented ------------------------------------------------------------------------------


def test_closure_cond_is_the_conventions_infinity_norm_condition_number():
    """docs/conventions.md: closure_cond is the ∞-norm condition number of the free columns, scaled by L."""
    import numpy as np

    import limbmodel
    from limbmodel.physics.closure import closure_jacobian

    trial = limbmodel.read_trial(demo_trial_path())
    limb = limbmodel.load(r1z_m=trial.r1z_m)
    motion = limbmodel.solve_displacement(limb, trial.inputs[:3], trial.t_s[:3])
    free = limb.other_indices(limbmodel.INPUTS)
    length = sum(limb.params.segment_lengths_m[b] for b in ("humerus", "radius"))
    for k in range(3):
        jf = closure_jacobian(limb, motion.q[k])[:, free]
        jf[[0, 1, 2, 6, 7, 8], :] /= length  # the translational rows of both loops (linear, then angular)
        jf[:, [j for j, i in enumerate(free) if i == limb.index("hD")]] *= length
        assert motion.closure_cond[k] == pytest.approx(np.linalg.cond(jf, np.inf), rel=1e-9)
        assert motion.closure_cond[k] != pytest.approx(np.linalg.cond(jf, 1), rel=1e-3)


def test_package_entry_point_runs():
    run = _limbmodel("--help")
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


def test_citation_cff_names_the_package_version():
    """CITATION.cff's software version follows limbmodel.__version__ (the one version string)."""
    import limbmodel

    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^version: (\S+)$", cff, flags=re.M).group(1) == limbmodel.__version__
