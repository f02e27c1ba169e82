"""MkDocs hook: the tables generated from the code, put in place of markers at build time.

A page holds a marker such as ``<!-- status-table -->`` on a line of its own; the build replaces it with
the table made from the installed package, so the documentation cannot drift from the code and no
generated copy is committed:

- ``<!-- status-table -->``: every :class:`limbmodel.status.Status` member and its meaning;
- ``<!-- cli-reference -->``: the help text of ``limbmodel`` and of each of its commands, from argparse;
- ``<!-- columns: FILE -->``: the columns of result file FILE (``displacement``, ``forces_three_actuator``,
  ``forces_multi_actuator``, ``velocities``, ``accelerations``), from the writers' column schema.

An unknown marker, or a result column that this file does not describe, fails the build. ``tests/test_docs.py``
checks these tables against the code's behaviour.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import tempfile
from functools import cache
from pathlib import Path

HELP_WIDTH = 100
"""Terminal width (characters) the CLI help text is wrapped to in the reference."""
SAMPLE_FRAMES = 12
"""Rows of the demo trial analysed to obtain the result columns (enough for the rates' splines)."""
MARKER = re.compile(r"^<!-- (status-table|cli-reference|columns: [a-z_]+) -->$", re.M)

# Unit and meaning of each result column, by a pattern of its name (the first that matches wins). Consecutive
# columns of one pattern share a table row when they differ only in the capture group numbered in the last field.
COLUMN_MEANINGS: tuple[tuple[str, str, str, int | None], ...] = (
    (r"t_s", "s", "time of the sample, as in the trial", None),
    (r"(theta\d+)_deg", "deg", "joint coordinate {0} (continuous: never wrapped into ±180°)", 0),
    (r"hD_mm", "mm", "radioulnar slide hD along −Y17", None),
    (r"closure_residual", "m, rad", "max-abs residual of the 12 closure equations at the solution", None),
    (r"closure_cond", "1", "unit-free ∞-norm condition number of the closure's free Jacobian", None),
    (r"(F\d\d)([xyz])_N", "N", "{1} (frame 0) of the force {0}", 1),
    (r"(T\d\d)([xyz])_Nm", "N·m", "{1} (frame 0) of the torque {0}, about its joint's point", 1),
    (r"tau_(\w+)_Nm", "N·m", "generalized force of the actuator along coordinate {0}", None),
    (r"tau_(\w+)_N", "N", "generalized force of the actuator along coordinate {0}", None),
    (r"cond", "1", "three-actuator singularity measure: condition number, lengths in humerus lengths", None),
    (r"singular", "", "`true` where `cond` is above `--singular-cond` or singular to working precision", None),
    (r"cond_si", "1", "the same condition number in SI units (metres and radians mixed); a diagnostic", None),
    (r"objective", "SI", "the load-sharing QP's objective J at the solution", None),
    (r"primal_residual", "N, N·m", "the QP's largest bound violation (0 without `--bound`)", None),
    (r"dual_residual", "SI", "the QP's stationarity residual (0 without `--bound`)", None),
    (r"iterations", "1", "iterations: Newton's (displacement) or ProxSuite's (multi-actuator, 0 if exact)", None),
    (r"(theta\d+)_deg_s", "deg/s", "angular velocity of {0}", 0),
    (r"(hD|r1x|r1y)_mm_s", "mm/s", "velocity of {0}", 0),
    (r"(theta\d+)_deg_s2", "deg/s²", "angular acceleration of {0}", 0),
    (r"(hD|r1x|r1y)_mm_s2", "mm/s²", "acceleration of {0}", 0),
    (r"velocity_residual", "SI", "max-abs loop velocity constraint J q̇ at the solution", None),
    (r"acceleration_residual", "SI", "max-abs loop acceleration constraint J q̈ + J̇ q̇ at the solution", None),
    (r"status", "", "per-frame status (see the status table); any other value than `ok` leaves the numbers NaN", None),
)

def on_page_markdown(markdown: str, page, config, files) -> str:
    """MkDocs event: replace every marker of the page with its generated table."""
    return MARKER.sub(lambda m: render(m.group(1)), markdown)


def render(marker: str) -> str:
    """The markdown that replaces ``<!-- marker -->``."""
    if marker == "status-table":
        return status_table()
    if marker == "cli-reference":
        return cli_reference()
    return column_table(marker.split(": ", 1)[1])


# --- statuses -----------------------------------------------------------------------------------------------


def status_table() -> str:
    """Markdown table of every per-frame status value and its meaning, in declaration order."""
    from limbmodel.status import STATUS_MEANINGS, Status

    rows = [f"| `{s.value}` | {STATUS_MEANINGS[s]} |" for s in Status]
    return "\n".join(["| status | meaning |", "|---|---|", *rows])


# --- command line -------------------------------------------------------------------------------------------


def cli_help(*args: str) -> str:
    """What ``limbmodel ARGS --help`` prints, wrapped to HELP_WIDTH columns."""
    from limbmodel.cli import get_argument_parser

    out = io.StringIO()
    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(HELP_WIDTH)
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            get_argument_parser().parse_args([*args, "--help"])
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous
    return out.getvalue()


def cli_commands() -> list[str]:
    """The sub-commands of ``limbmodel``, in the order its help lists them."""
    text = cli_help().split("\n  COMMAND\n", 1)[1].split("\n\n", 1)[0]
    return re.findall(r"^    (\S+)", text, flags=re.M)


def cli_reference() -> str:
    """One section per command: the help text argparse prints, in a code block."""
    parts = ["### `limbmodel`", "", "```text", cli_help().rstrip(), "```"]
    for command in cli_commands():
        parts += ["", f"### `limbmodel {command}`", "", "```text", cli_help(command).rstrip(), "```"]
    return "\n".join(parts)


# --- result columns -----------------------------------------------------------------------------------------


@cache
def result_columns() -> dict[str, list[tuple[str, str]]]:
    """File stem -> [(column name, %-format)] of each result file, from a short analysis of the demo trial."""
    from limbmodel import analyze, demo_trial_path, read_trial
    from limbmodel.io import writers

    lines = Path(demo_trial_path()).read_text().splitlines()[: SAMPLE_FRAMES + 1]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sample.csv"
        path.write_text("\n".join(lines) + "\n")
        result = analyze(read_trial(path), dynamics=True)
    schema = {
        "displacement": writers.displacement_columns(result.motion),
        "forces_three_actuator": writers.three_actuator_columns(result.three[1.0]),
        "forces_multi_actuator": writers.multi_actuator_columns(result.multi[1.0]),
        "velocities": writers.rates_columns(result.rates, 1),
        "accelerations": writers.rates_columns(result.rates, 2),
    }
    return {stem: [(name, fmt) for name, _, fmt in columns] for stem, columns in schema.items()}


def describe_column(name: str) -> tuple[int, tuple[str, ...]]:
    """(index in COLUMN_MEANINGS, captured groups) of a result column; KeyError if no pattern describes it."""
    for index, (pattern, _, _, _) in enumerate(COLUMN_MEANINGS):
        m = re.fullmatch(pattern, name)
        if m:
            return index, m.groups()
    raise KeyError(f"result column {name!r} is not described in docs/_hooks/tables.py COLUMN_MEANINGS")


def _precision(fmt: str) -> str:
    m = re.fullmatch(r"%\.(\d+)([fe])", fmt)
    if m is None:
        return "text" if fmt == "%s" else "integer" if fmt == "%.0f" else fmt
    digits = int(m.group(1))
    if digits == 0:
        return "integer"
    return f"{digits} decimals" if m.group(2) == "f" else f"{digits + 1} significant digits"


def column_table(stem: str) -> str:
    """Markdown table of the columns of result file ``stem``, in file order."""
    columns = result_columns()[stem]
    groups: list[list[tuple[str, int, tuple[str, ...]]]] = []
    for name, _ in columns:
        index, captured = describe_column(name)
        varying = COLUMN_MEANINGS[index][3]
        if groups and groups[-1][0][1] == index and varying is not None:
            previous = groups[-1][0][2]
            if all(a == b for i, (a, b) in enumerate(zip(previous, captured, strict=True)) if i != varying):
                groups[-1].append((name, index, captured))
                continue
        groups.append([(name, index, captured)])
    formats = dict(columns)
    rows = ["| column | unit | meaning | printed with |", "|---|---|---|---|"]
    for group in groups:
        names = [g[0] for g in group]
        _, unit, meaning, _ = COLUMN_MEANINGS[group[0][1]]
        captured = list(zip(*(g[2] for g in group), strict=True))  # per capture group, its value in each column
        values = [v[0] if len(set(v)) == 1 else ", ".join(v) if len(v) <= 3 else f"{v[0]} … {v[-1]}" for v in captured]
        shown = ", ".join(f"`{n}`" for n in names) if len(names) <= 3 else f"`{names[0]}` … `{names[-1]}`"
        rows.append(f"| {shown} | {unit} | {meaning.format(*values)} | {_precision(formats[names[0]])} |")
    return "\n".join([*rows, "", f"{len(columns)} columns, in this order."])
