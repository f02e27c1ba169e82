"""Command-line interface: ``limbmodel analyze``, ``demo``, ``view``, ``model``, ``export-opensim``.

Exit codes: 0 every frame solved; 1 some frames failed (results written with a per-frame
status); 2 bad input or another run holds ``--out`` (nothing changed); 3 an output could not
be written (previous results untouched); 4 internal error (one line; ``--debug`` shows the
traceback); 130 SIGINT, 143 SIGTERM, 129 SIGHUP: interrupted (previous results untouched).

Every output of a run is staged beside ``--out`` and swapped in as one set only when all of it
is written (:class:`limbmodel.io.files.ResultSet`). SIGINT, SIGTERM and SIGHUP are acted on
between frames and files (:class:`InterruptGuard`).

This module imports only the standard library and :mod:`limbmodel.names` at start-up:
Ctrl-C is caught from the first moment of :func:`main`, and the heavy libraries load
inside it.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import textwrap
import threading
import time
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from limbmodel.errors import LimbModelError, OutputBusyError, OutputError
from limbmodel.names import (
    COORDINATES,
    DEFAULT_ACTUATORS,
    DEFAULT_SINGULAR_COND,
    DEFAULT_SPIKE_THRESHOLD,
    PAPER_S1_M,
    QP_VARIABLES,
)

if TYPE_CHECKING:
    from limbmodel.pipeline import TrialAnalysis

EXIT_OK, EXIT_FRAMES_FAILED, EXIT_BAD_INPUT, EXIT_OUTPUT_FAILED, EXIT_INTERNAL_ERROR = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 128 + signal.SIGINT
"""Exit code after SIGINT (130); after another handled signal it is 128 + its number (SIGTERM 143)."""
HANDLED_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
TRIAL_COLUMNS_HELP = (
    "Trial CSV columns (units in the names): t_s, r1x_mm|r1x_m, r1y_mm|r1y_m, r1z_mm|r1z_m (constant), "
    "theta11_deg|theta11_rad, Fdx_N, Fdy_N, Fdz_N (frame 0), Tdx_Nm, Tdy_Nm, Tdz_Nm (frame 7). Instead of "
    "r1x, r1y, theta11, any 3 of the 15 coordinates may be the inputs (theta7_deg, hD_mm, ...; see --inputs)."
)
EXIT_CODES_HELP = (
    "Exit codes: 0 all frames solved; 1 some frames failed or singular (written with per-frame status); "
    "2 bad input or --out in use by another run (nothing changed); 3 an output could not be written "
    "(previous results untouched); 4 internal error (--debug shows the traceback); "
    "130 (SIGINT), 143 (SIGTERM) or 129 (SIGHUP) interrupted (previous results untouched). "
    "All result files of a run replace the previous ones in --out together, or not at all."
)
DEMO_LOAD_SCALES = (1.0, 1.5, 2.0)
SUBJECT_HELP = (
    "subject TOML file (default: the paper's 75 kg subject); keys, all optional: mass_kg, "
    "upper_arm_mass_fraction, forearm_mass_fraction, radius_mass_share, upper_arm_scale, forearm_scale, "
    "gravity_m_s2 and a [points_mm] table of bone vectors"
)


class Interrupted(KeyboardInterrupt):
    """A handled signal (SIGINT, SIGTERM, SIGHUP) acted on; ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.signum = signum


class InterruptGuard:
    """Turns SIGINT, SIGTERM and SIGHUP into a request acted on at safe points (between frames and files).

    Python's default handler raises KeyboardInterrupt wherever SIGINT lands, even inside a
    finalizer, where it is swallowed, and SIGTERM kills at once. Here the first signal sets a
    flag that :meth:`check` turns into :class:`Interrupted`; a second one interrupts at once.
    Only the main thread can install signal handlers; elsewhere the guard does nothing.
    """

    def __init__(self):
        self.signum: int | None = None
        self.committed = False  # set once the new result set is in --out: a signal then no longer undoes anything
        self._previous: dict[int, object] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in HANDLED_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)

    @property
    def requested(self) -> bool:
        """Whether a handled signal arrived since the guard was installed."""
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise Interrupted(signum)
        self.signum = signum

    def check(self) -> None:
        """Raise :class:`Interrupted` if a handled signal arrived since the guard was installed."""
        if self.signum is not None:
            raise Interrupted(self.signum)

    def restore(self) -> None:
        """Put back the previous signal handlers."""
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}


class StderrProgress:
    """Per-stage progress on stderr: a live counter on a terminal, one line per stage otherwise.

    ``interrupt`` (if given) is checked on every call, so Ctrl-C stops a run between frames.
    """

    def __init__(self, stream=None, quiet: bool = False, interrupt: InterruptGuard | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.quiet, self.interrupt = quiet, interrupt
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._stage, self._last = None, 0.0
        self._t0 = self._previous = time.perf_counter()

    def __call__(self, stage: str, done: int, total: int) -> None:
        """Report ``done`` of ``total`` frames of ``stage``; a stage is timed from its ``done = 0`` call, else from
        the previous call (the end of the previous stage, or the creation of this object)."""
        if self.interrupt is not None:
            self.interrupt.check()
        if self.quiet:
            return
        now = time.perf_counter()
        if stage != self._stage:
            self._stage, self._last = stage, 0.0
            self._t0 = now if done == 0 else self._previous
        self._previous = now
        if self.tty and (now - self._last > 0.1 or done == total):
            self._last = now
            self.stream.write(f"\r{stage}: {done}/{total} frames")
        if done == total:
            took = format_duration(now - self._t0)
            self.stream.write(f"{'' if self.tty else stage + ':'} {total} frames in {took}\n")
        self.stream.flush()


def format_duration(seconds: float) -> str:
    """A duration with 3 significant digits in a unit that suits it: '12.3 µs', '45.1 ms', '2.35 s', '125 s'."""
    for unit, factor in (("µs", 1e6), ("ms", 1e3)):
        if seconds * factor < 999.5:
            return f"{seconds * factor:.3g} {unit}"
    return f"{seconds:.3g} s" if seconds < 999.5 else f"{seconds:.0f} s"


def route_warnings(quiet: bool) -> warnings.catch_warnings:
    """Python warnings (NumPy's, SciPy's, matplotlib's RuntimeWarnings...) during a command: ignored with
    ``--quiet``, else each shown once per place as one line on stderr, ``limbmodel: warning: ...``.

    Returns the entered ``catch_warnings`` context; exiting it restores the caller's warning filters. Pool
    workers forked meanwhile (``batch``) inherit the filters.
    """
    context = warnings.catch_warnings()
    context.__enter__()
    if quiet:
        warnings.simplefilter("ignore")
    else:
        warnings.showwarning = _show_warning
    return context


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"limbmodel: warning: {category.__name__}: {message}", file=sys.stderr)


def summarize(result: TrialAnalysis, stream=None) -> None:
    """One line per analysis on stderr (or ``stream``): frames ok, and the others counted by status.

    The displacement's max closure residual is over its solved frames ('ok'), whose residual meets the
    tolerance; the failed ones are counted instead (their residual is not a result).
    """
    from limbmodel.status import status_counts

    stream = stream if stream is not None else sys.stderr
    m = result.motion
    n = len(m)

    def counts(status, ignore: tuple[str, ...] = ()) -> str:
        """' (unreachable 3, no_convergence 1)': the frames not ok (nor in ``ignore``), by status; '' if none."""
        other = [s for s in status if s != "ok" and s not in ignore]
        return f" ({status_counts(other)})" if other else ""

    ok = int(m.ok.sum())
    line = f"displacement: {ok}/{n} frames ok{counts(m.status)}"
    if ok:
        solved = "" if ok == n else f" over the {ok} solved frames"
        line += f", max closure residual {m.closure_residual[m.ok].max():.1e}{solved}"
    print(line, file=stream)
    if result.conditioning is not None:
        print(f"conditioning: {result.conditioning.summary()}", file=stream)
    rates = result.rates
    if rates is not None:
        filtered = f", inputs low-passed at {rates.lowpass_hz:g} Hz" if rates.lowpass_hz is not None else ""
        print(f"rates: {int(rates.ok.sum())}/{n} frames ok{counts(rates.status)}{filtered}; force analyses are "
              "dynamic", file=stream)  # fmt: skip
    from limbmodel.io.files import scale_text

    for k, r in result.three.items():
        sing = int(r.singular.sum())
        note = f", {sing} singular (actuators {','.join(r.actuators)}; forces not reported there)" if sing else ""
        ok3 = int((r.status == "ok").sum())
        print(f"three-actuator k={scale_text(k)}: {ok3}/{n} frames ok{counts(r.status, ('singular',))}{note}",
              file=stream)  # fmt: skip
    for k, r in result.multi.items():
        print(f"multi-actuator k={scale_text(k)}: {int((r.status == 'ok').sum())}/{n} frames ok{counts(r.status)}",
              file=stream)  # fmt: skip
    for k, r in getattr(result, "muscles", {}).items():
        dominated = int((r.status == "reserve_dominated").sum())
        note = f", {dominated} reserve-dominated" if dominated else ""
        print(f"muscle-driven k={scale_text(k)}: {int((r.status == 'ok').sum())}/{n} frames ok{note}", file=stream)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, but lines break only at spaces: never inside a name such as ``theta11_deg``,
    ``--singular-cond`` or a comma list like ``theta1,theta2,theta3``."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        text = self._whitespace_matcher.sub(" ", text).strip()
        return textwrap.wrap(text, width, break_on_hyphens=False, break_long_words=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        text = self._whitespace_matcher.sub(" ", text).strip()
        return textwrap.fill(text, width, initial_indent=indent, subsequent_indent=indent, break_on_hyphens=False,
                             break_long_words=False)  # fmt: skip


class ArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose help uses :class:`HelpFormatter`; sub-commands inherit it."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


class VersionAction(argparse.Action):
    """``--version``: limbmodel's version and the Pinocchio and ProxSuite it runs on (imported only then)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def version_text() -> str:
    """'limbmodel X.Y.Z (Pinocchio A.B.C, ProxSuite D.E.F, Python G.H.I)'."""
    import platform

    from limbmodel import __version__

    parts = []
    for label, module in (("Pinocchio", "pinocchio"), ("ProxSuite", "proxsuite")):
        try:
            parts.append(f"{label} {__import__(module).__version__}")
        except Exception:  # noqa: BLE001  (a broken install is reported, not raised)
            parts.append(f"{label} not importable")
    return f"limbmodel {__version__} ({', '.join(parts)}, Python {platform.python_version()})"


def _load_scales(text: str) -> tuple[float, ...]:
    """``--load-scale 1,1.5,2``: comma-separated numbers (their range and distinctness: ``check_options``)."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"load scales are comma-separated numbers such as 1,1.5,2; got '{text}'"
        ) from None


NUMERIC_OPTIONS = ("--weights", "--load-scale", "--s1", "--singular-cond", "--lowpass-hz")
"""Options whose value may start with '-' (a negative number or -inf), to be refused by the option's own check."""
_NEGATIVE_VALUE = re.compile(r"-(?:\d|\.\d|inf|nan)", re.IGNORECASE)


def _attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``--weights -1,1,1,1,1`` as ``--weights=-1,1,1,1,1``, for each of :data:`NUMERIC_OPTIONS`.

    argparse takes a value that starts with '-' and is not a plain negative number (``-1,1``, ``-inf``) for an
    option, and says "expected one argument"; attached, the value reaches the option's own check, whose message
    says what is valid (weights > 0, load scales >= 0...).
    """
    out: list[str] = []
    follows_option = False
    for arg in argv:
        if follows_option and _NEGATIVE_VALUE.match(arg):
            out[-1] = f"{out[-1]}={arg}"
            follows_option = False
            continue
        out.append(arg)
        follows_option = arg in NUMERIC_OPTIONS
    return out


def _actuators(text: str) -> tuple[str, ...]:
    return tuple(a.strip() for a in text.split(",") if a.strip())


def _weights(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(w) for w in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"weights must be 5 comma-separated numbers w1,...,w5, got '{text}'") from None
    if len(values) != 5:
        raise argparse.ArgumentTypeError(f"weights must be 5 comma-separated numbers w1,...,w5, got {len(values)}")
    return values


def _bound(text: str) -> tuple[str, tuple[float, float]]:
    try:
        name, rng = text.split("=")
        lo, hi = (float(v) for v in rng.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a bound reads NAME=LOW:HIGH (SI), e.g. T32x_Nm=-5:5; got '{text}'") from None
    return name.strip(), (lo, hi)


def _cutoff(text: str) -> str | float:
    """``--lowpass-hz F|auto|none``: a number of Hz, 'auto' or 'none' (its range: the conditioning's check)."""
    if text.strip().lower() in ("auto", "none"):
        return text.strip().lower()
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a cut-off is a number of Hz, 'auto' or 'none'; got '{text}'") from None


def _on_off(text: str) -> bool:
    if text.lower() not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"must be 'on' or 'off', got '{text}'")
    return text.lower() == "on"


def _whole(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got '{text}'")
    return value


def conditioning_options(p: argparse.ArgumentParser) -> None:
    """--lowpass-hz, --lowpass-loads-hz, --spikes, --spike-threshold, --fill-gaps, --r1z-tolerance-mm."""
    g = p.add_argument_group("signal conditioning of the inputs and loads (docs/conditioning.md)")
    g.add_argument("--lowpass-hz", type=_cutoff, default=None, metavar="F|auto|none",
                   help="low-pass r1x, r1y, θ11 and the loads F_d, T_d before the analyses (static and dynamic "
                   "alike): zero-lag 4th-order Butterworth, -3 dB at F Hz (0 < F < Nyquist; needs uniform "
                   "sampling); auto: the cut-off by Winter's residual analysis; none (default): unfiltered",
                   )  # fmt: skip
    g.add_argument("--lowpass-loads-hz", type=_cutoff, default=None, metavar="F|auto",
                   help="another cut-off for the loads F_d, T_d (default: the inputs')")  # fmt: skip
    g.add_argument("--spikes", type=_on_off, default=True, metavar="on|off",
                   help="the spike test (Hampel) on every input and load channel: a spike's frame gets the status "
                   "input_spike and NaN numbers (default on)")  # fmt: skip
    g.add_argument("--spike-threshold", type=float, default=DEFAULT_SPIKE_THRESHOLD, metavar="K",
                   help="a sample departing from its 11-sample median by more than K robust standard deviations "
                   f"is a spike (default {DEFAULT_SPIKE_THRESHOLD:g})")  # fmt: skip
    g.add_argument("--fill-gaps", type=_whole, default=0, metavar="N",
                   help="bridge runs of up to N missing or spiked samples by cubic interpolation: status "
                   "interpolated, with numbers (default 0: none)")  # fmt: skip
    g.add_argument("--r1z-tolerance-mm", type=float, default=1.0, metavar="MM",
                   help="largest spread of r1z over the trial accepted as jitter; the median is used "
                   "(default 1)")  # fmt: skip


def inputs_option(p: argparse.ArgumentParser) -> None:
    """--inputs: which 3 coordinate columns of the trial are the displacement's inputs."""
    p.add_argument("--inputs", default=None, metavar="A,B,C",
                   help="the 3 coordinates the trial carries as its inputs, e.g. theta7,r1x,r1y; needed only when "
                   "the file has more than 3 coordinate columns (default: its 3 coordinate columns, e.g. the "
                   "robot's r1x, r1y, theta11; docs/guide/trials.md)")  # fmt: skip


def dynamics_options(p: argparse.ArgumentParser) -> None:
    """--dynamics and --damping: the dynamic analysis along the measured motion."""
    g = p.add_argument_group("dynamics (Newton–Euler along the measured motion)")
    g.add_argument("--dynamics", action="store_true",
                   help="include the bones' inertia: joint rates from not-a-knot splines of r1x, r1y, θ11 (low-passed "
                   "with --lowpass-hz); also writes velocities.csv and accelerations.csv (and, with figures, a "
                   "static vs dynamic comparison)")  # fmt: skip
    g.add_argument("--damping", default=None, metavar="COORD=B,...",
                   help="viscous joint damping tau = -b q', e.g. theta4=0.02,theta9=0.01; b in N·m·s/rad for "
                   "angles, N·s/m for hD, r1x, r1y (needs --dynamics; enters the three-actuator frictionless "
                   "conditions, not the multi-actuator analysis, whose joint wrenches include it)")  # fmt: skip


def get_argument_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``limbmodel`` command."""
    parser = ArgumentParser(
        prog="limbmodel",
        description="Displacement and force analyses of the F_R-SUCr-S upper-limb model (Chiou et al., J. CSME 2018). "
        "SI inside (m, rad, N, N·m); units are part of every file column's name.",
        epilog=EXIT_CODES_HELP,
    )
    parser.add_argument(
        "--version", action=VersionAction, help="print limbmodel's version (and Pinocchio's, ProxSuite's)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
        p.add_argument("--overwrite", action="store_true", help="replace result files already in --out")
        p.add_argument("--actuators", type=_actuators, default=DEFAULT_ACTUATORS,
                       help=f"3 actuated coordinates, comma-separated (default {','.join(DEFAULT_ACTUATORS)}); "
                       f"any of {', '.join(COORDINATES)}")  # fmt: skip
        p.add_argument("--s1", type=float, default=PAPER_S1_M,
                       help=f"F43 scale factor s1 of the QP, m (default {PAPER_S1_M:g}, the paper's)")  # fmt: skip
        p.add_argument("--weights", type=_weights, default=None, help="QP weights w1,w2,w3,w4,w5 (default 1,1,1,1,1)")
        p.add_argument("--bound", type=_bound, action="append", default=[], metavar="NAME=LOW:HIGH",
                       help="bound a QP variable (SI), e.g. T32x_Nm=-5:5; repeatable. Variables: "
                       + ", ".join(QP_VARIABLES))  # fmt: skip
        p.add_argument("--singular-cond", type=float, default=DEFAULT_SINGULAR_COND,
                       help="threshold on the three-actuator singularity measure `cond`: the dimensionless "
                       "condition number of the 12x12 frictionless-closure matrix, lengths in humerus lengths; "
                       f"frames above it are singular (default {DEFAULT_SINGULAR_COND:g})")  # fmt: skip
        p.add_argument(
            "--quiet",
            action="store_true",
            help="print nothing but errors and the reason for exit 1 (no progress, no summary, no warnings)",
        )
        p.add_argument("--subject", type=Path, default=None, help=SUBJECT_HELP)
        p.add_argument("--debug", action="store_true", help="on an internal error, print the full traceback")
        dynamics_options(p)
        conditioning_options(p)
        inputs_option(p)

    epilog = f"{TRIAL_COLUMNS_HELP} {EXIT_CODES_HELP}"
    pa = sub.add_parser(
        "analyze", help="analyze a trial CSV (columns in docs/guide/trials.md, units in the names)", epilog=epilog
    )
    pa.add_argument("trial", type=Path, help="trial CSV file")
    pa.add_argument("--load-scale", type=_load_scales, default=(1.0,), metavar="K[,K...]",
                    help="factor k on the robot load F_d, T_d (default 1); several, comma-separated (1,1.5,2), "
                    "analyse each: forces_*_actuator_k{K}.csv, no suffix for k = 1")  # fmt: skip
    pa.add_argument("--plots", action="store_true", help="also write the PNG figures (off by default)")
    pa.add_argument("--report", action="store_true", help="also write report.md, with the figures (as demo does)")
    pa.add_argument("--muscles", nargs="?", const="default", default=None, metavar="FILE",
                    help="also run the muscle-driven analysis (static optimization, joint contact forces): "
                    "muscles.csv and forces_muscle_driven.csv; FILE is a muscle set TOML (default: the shipped "
                    "Holzbaur et al. 2005 set; docs/muscles.md). Put it after the trial")  # fmt: skip
    common(pa)
    pd = sub.add_parser(
        "demo", help=f"analyze the bundled paper-like trial at k = {', '.join(map(str, DEMO_LOAD_SCALES))}, "
        "with figures and report.md", epilog=EXIT_CODES_HELP,
    )  # fmt: skip
    common(pd)
    pv = sub.add_parser("view", help="animate a trial's solved motion in MeshCat (needs the [viz] extra)",
                        epilog=TRIAL_COLUMNS_HELP)  # fmt: skip
    pv.add_argument("trial", type=Path, nargs="?", default=None, help="trial CSV file (default: the demo trial)")
    pv.add_argument("--html", type=Path, default=None, help="write a self-contained HTML animation here and exit")
    pv.add_argument("--fps", type=float, default=None,
                    help="playback rate of the shown frames in frames per second, Hz (default: real time)")  # fmt: skip
    pv.add_argument("--forces", action="store_true", help="draw the multi-actuator joint-force arrows")
    pv.add_argument("--muscles", nargs="?", const="default", default=None, metavar="FILE",
                    help="draw the muscle paths coloured by activation (default set, or a set TOML)")  # fmt: skip
    pv.add_argument("--max-frames", type=int, default=None, metavar="N",
                    help="show at most N frames, decimating longer trials to every k-th sample (default: 2000, "
                    "which keeps the HTML under about 6 MB)")  # fmt: skip
    pv.add_argument("--overwrite", action="store_true", help="replace an existing --html file")
    pv.add_argument("--quiet", action="store_true", help="print nothing but errors (no progress)")
    pv.add_argument("--subject", type=Path, default=None, help=SUBJECT_HELP)
    inputs_option(pv)
    pm = sub.add_parser("model", help="a subject's limb: print its masses and bone lengths, write its URDF",
                        epilog=EXIT_CODES_HELP)  # fmt: skip
    pm.add_argument("--subject", type=Path, default=None, help=SUBJECT_HELP)
    pm.add_argument("--urdf", type=Path, default=None, help="write the subject's URDF to this file")
    pm.add_argument("--overwrite", action="store_true", help="replace an existing --urdf file")
    po = sub.add_parser(
        "export-opensim", help="write the limb as an OpenSim 4.x model (model.osim) and a trial's motion (motion.mot)",
        description="Write DIR/model.osim: the limb as an OpenSim 4.x model, with the package's coordinate names "
        "and signs, the two loops closed by WeldConstraints. With a trial, solve its displacement and write "
        "DIR/motion.mot (time, then the 15 coordinates; angles in degrees, hD, r1x, r1y in m); frames that do not "
        "solve are left out. With --subject, the model (masses, inertias, bone vectors) and the motion are the "
        "subject's. OpenSim is not needed to export.", epilog=f"{TRIAL_COLUMNS_HELP} {EXIT_CODES_HELP}",
    )  # fmt: skip
    po.add_argument("trial", type=Path, nargs="?", default=None, help="trial CSV file (optional)")
    inputs_option(po)
    po.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created if missing)")
    po.add_argument("--overwrite", action="store_true", help="replace model.osim / motion.mot already in DIR")
    po.add_argument("--quiet", action="store_true", help="print nothing but errors")
    po.add_argument("--subject", type=Path, default=None, help=SUBJECT_HELP)
    po.add_argument("--muscles", nargs="?", const="default", default=None, metavar="FILE",
                    help="add a muscle set TOML (default: the shipped set) as PathActuators")  # fmt: skip
    po.add_argument("--debug", action="store_true", help="on an internal error, print the full traceback")
    pv.add_argument("--debug", action="store_true", help="on an internal error, print the full traceback")
    _add_batch_parser(sub, pa)
    return parser


BATCH_HELP = (
    "analyze many trials: DIR/<trial stem>/ gets the files analyze writes (run.json included), "
    "DIR/summary.csv one row per trial"
)


def _add_batch_parser(sub, analyze_parser: argparse.ArgumentParser) -> None:
    """``batch``: every option of ``analyze`` (copied from its parser, so new ones come along), plus its own."""
    pb = sub.add_parser(
        "batch", help=BATCH_HELP, description="Analyze many trials: DIR/<trial stem>/ gets the files analyze "
        "writes (run.json included), DIR/summary.csv one row per trial (DIR is --out). Every trial is read and "
        "checked before "
        "any work starts; a trial with bad input is reported in the summary and the others still run. A trial "
        "folder that already holds results refuses the whole batch (exit 2, nothing written, summary.csv "
        "unchanged) unless --overwrite is given. The exit "
        "code is the worst of the trials' (0, 1, 2, 3, 4 as for analyze); 130/143 if interrupted.",
        epilog=f"{TRIAL_COLUMNS_HELP} {EXIT_CODES_HELP}",
    )  # fmt: skip
    pb.add_argument("trials", type=Path, nargs="+", metavar="TRIAL.csv", help="trial CSV files")
    for action in analyze_parser._actions:  # argparse's own `parents=` mechanism shares actions the same way
        if action.option_strings and action.dest != "help":
            pb._add_action(action)
    pb.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                    help="trials analysed at once in a local process pool (default: the CPU cores)")  # fmt: skip
    pb.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the trials on an existing dask.distributed cluster, e.g. tcp://HOST:8786 "
                    "(needs the [dask] extra); workers need no shared filesystem")  # fmt: skip
    pb.add_argument("--resume", action="store_true",
                    help="skip a trial whose folder is complete and was made from the same trial bytes and options "
                    "(its run.json says so, and its files have the sizes and SHA-256 run.json records); a skipped "
                    "trial keeps its recorded outcome")  # fmt: skip


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got '{text}'")
    return value


def _batch_command(args: argparse.Namespace, interrupt: InterruptGuard, command_line: Sequence[str]) -> int:
    """``batch``: a thin wrapper of :func:`limbmodel.batch.run_batch`."""
    from limbmodel.batch import run_batch
    from limbmodel.batch.runner import check_backend

    check_backend(args.jobs, args.scheduler)  # before the subject is read (run_batch checks it again)
    analysis = _analysis_kwargs(args, _scales_of(args))
    try:
        report = run_batch(
            args.trials, args.out, analysis=analysis, subject=args.subject, plots=args.plots or args.report,
            report=args.report, overwrite=args.overwrite,
            resume=args.resume, jobs=args.jobs, scheduler=args.scheduler, options=args, command_line=command_line,
            quiet=args.quiet, interrupt=interrupt.check,
        )  # fmt: skip
    except KeyboardInterrupt as e:
        written = getattr(e, "written", None)
        if not written:
            raise  # nothing committed: main's "previous results untouched" is true
        signum = e.signum if isinstance(e, Interrupted) else signal.SIGINT
        print(f"\nlimbmodel: interrupted by {signal.Signals(signum).name}; {len(written)} trial folders written "
              f"before it stay (complete): {', '.join(written)}; the other trials' folders and summary.csv are "
              "untouched", file=sys.stderr)  # fmt: skip
        return 128 + signum
    print(report.describe(), file=sys.stderr)
    return report.exit_code


def _scales_of(args: argparse.Namespace) -> tuple[float, ...]:
    """The load scales k a command analyses: the demo's three, else ``--load-scale``'s."""
    return DEMO_LOAD_SCALES if args.command == "demo" else tuple(args.load_scale)


def _analysis_kwargs(args: argparse.Namespace, load_scales: Sequence[float]) -> dict:
    """The keyword arguments of :func:`limbmodel.pipeline.analyze` that the options ask for (checked).

    ``analyze``, ``demo`` and every trial of ``batch`` run the analysis with these; an option that
    changes the analysis is mapped here, once.
    """
    from limbmodel.physics.sharing import SharingWeights, bound_mapping
    from limbmodel.pipeline import check_options

    w = args.weights or (1.0,) * 5
    from limbmodel.signal import ConditioningOptions

    dynamics = {"dynamics": args.dynamics, "lowpass_hz": args.lowpass_hz, "damping": args.damping}
    conditioning = {
        "lowpass_loads_hz": args.lowpass_loads_hz, "spikes": args.spikes, "spike_threshold": args.spike_threshold,
        "fill_gaps": args.fill_gaps, "r1z_tolerance_m": args.r1z_tolerance_mm * 1e-3,
    }  # fmt: skip
    kwargs = dict(
        actuators=args.actuators, load_scales=tuple(load_scales), weights=SharingWeights(args.s1, *w),
        bounds=bound_mapping(args.bound), singular_cond=args.singular_cond, params=_subject_params(args.subject),
        **dynamics, **conditioning,
    )  # fmt: skip
    check_options(kwargs["actuators"], kwargs["load_scales"], kwargs["bounds"], kwargs["singular_cond"], **dynamics)
    ConditioningOptions(args.lowpass_hz, **conditioning)  # every conditioning option checked before any work
    if getattr(args, "muscles", None) is not None:  # read now: a bad file is bad input before any analysis
        from limbmodel.muscles.analysis import as_muscle_set

        kwargs["muscles"] = as_muscle_set(args.muscles)
    figures = args.command == "demo" or getattr(args, "plots", False) or getattr(args, "report", False)
    kwargs["compare_static"] = bool(figures and args.dynamics)  # the static vs dynamic figure needs both
    return kwargs


def _analyze_command(args: argparse.Namespace, interrupt: InterruptGuard, command_line: Sequence[str] = ()) -> int:
    """``analyze`` and ``demo``: read, check, analyze, write (run.json included); the heavy modules load here."""
    import hashlib

    from limbmodel.io import files, run_record
    from limbmodel.io.demo import demo_trial_path
    from limbmodel.io.trial import read_trial
    from limbmodel.pipeline import analyze

    started_utc, t0 = run_record.utc_now(), time.perf_counter()
    trial_path = demo_trial_path() if args.command == "demo" else args.trial
    scales = _scales_of(args)
    kwargs = _analysis_kwargs(args, scales)
    interrupt.check()
    digest = hashlib.sha256()
    trial = read_trial(trial_path, digest=digest, r1z_tolerance_m=kwargs["r1z_tolerance_m"], inputs=args.inputs)
    with_report = args.command == "demo" or args.report
    figures = with_report or args.plots
    names = files.planned_files(scales, dynamics=args.dynamics, muscles="muscles" in kwargs)
    if figures:
        from limbmodel.report.markdown import planned_report_files

        muscles = "muscles" in kwargs
        names += planned_report_files(scales, with_report=with_report, dynamics=args.dynamics, muscles=muscles)
    names.append(run_record.RUN_RECORD)
    interrupt.check()
    with files.ResultSet(args.out, names, args.overwrite) as result_set:
        if result_set.cleaned:  # files were deleted: said even with --quiet
            print(f"limbmodel: removed {len(result_set.cleaned)} leftovers of an interrupted run", file=sys.stderr)
        progress = StderrProgress(quiet=args.quiet, interrupt=interrupt)
        result = analyze(trial, **kwargs, progress=progress)
        before_each = lambda name: interrupt.check()  # noqa: E731  (a signal is acted on between files)
        files.write_results(result, result_set.stage, before_each=before_each)
        if figures:
            from limbmodel.report.markdown import write_figures_and_report

            write_figures_and_report(result, result_set.stage, with_report=with_report, before_each=before_each,
                                     subject_path=args.subject)  # fmt: skip
        interrupt.check()
        trial_record = (trial_path, digest.hexdigest(), len(trial))
        _write_run_json(result_set, result, args, command_line, kwargs["params"], trial_record, started_utc, t0)
        try:
            paths = result_set.commit()
        finally:  # a second signal may interrupt once the new set is in place
            interrupt.committed = result_set.committed
    if interrupt.requested:  # it came during the commit, which finished: the run is complete
        name = signal.Signals(interrupt.signum).name
        print(f"limbmodel: {name} arrived during the commit; the new results are in {args.out}", file=sys.stderr)
    if not args.quiet:
        summarize(result)
        print(f"wrote {len(paths)} files to {args.out}", file=sys.stderr)
    from limbmodel.io.trial import unit_hints
    from limbmodel.signal.hints import rates_noise_hint

    hints = unit_hints(trial, most_failed=2 * int((~result.motion.ok).sum()) > len(result.motion))
    if args.dynamics and args.lowpass_hz is None:  # differentiating noise is never silent
        hints += rates_noise_hint(result)
    for hint in hints:
        print(f"limbmodel: hint: {hint}", file=sys.stderr)
    # The demo crosses a three-actuator singularity on purpose: flagged there, not failed.
    failed = result.failed_frames(singular_is_failure=args.command != "demo")
    if failed:  # the reason for exit 1: printed even with --quiet
        print(f"{failed} frames have no valid result; see the status columns", file=sys.stderr)
        return EXIT_FRAMES_FAILED
    return EXIT_OK


def _write_run_json(result_set, result, args, command_line, params, trial_record, started_utc: str, t0: float) -> None:
    """Write run.json into the result set's staging directory, describing the files staged there.

    ``trial_record`` is (trial path, SHA-256 of the bytes read, frames); ``t0`` the run's start (perf_counter, s).
    """
    trial_path, trial_sha256, frames = trial_record
    from limbmodel.io import files, run_record

    staged = [n for n in result_set.names if n != run_record.RUN_RECORD]
    record = run_record.build_run_record(
        files=staged, statuses=files.output_statuses(result), command_line=command_line, options=args,
        subject=run_record.subject_record(args.subject, params), trial_path=trial_path,
        trial_sha256=trial_sha256, frames=frames, started_utc=started_utc, wall_s=time.perf_counter() - t0,
        directory=result_set.stage,
        conditioning=None if result.conditioning is None else result.conditioning.to_json(),
    )  # fmt: skip
    run_record.write_run_record(result_set.stage, record)


def _export_opensim_command(args: argparse.Namespace, interrupt: InterruptGuard) -> int:
    """``export-opensim``: the model, and with a trial its solved motion (frames that fail are left out)."""
    import warnings

    from limbmodel.interop.opensim import export_opensim
    from limbmodel.io.trial import read_trial

    params = _subject_params(args.subject)
    interrupt.check()
    trial = read_trial(args.trial, inputs=args.inputs) if args.trial is not None else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the omitted frames are reported below
        muscles = None
        if args.muscles is not None:
            from limbmodel.muscles.analysis import as_muscle_set

            muscles = as_muscle_set(args.muscles)
        result = export_opensim(args.out, trial, params=params, overwrite=args.overwrite, muscles=muscles)
    interrupt.check()
    if not args.quiet:
        print(f"wrote {result.model_path}", file=sys.stderr)
        if result.motion_path is not None:
            print(f"wrote {result.motion_path} ({result.frames_written} frames)", file=sys.stderr)
    if result.frames_omitted:  # the reason for exit 1: printed even with --quiet
        print(f"{result.frames_omitted} frames did not solve and are not in the motion", file=sys.stderr)
        return EXIT_FRAMES_FAILED
    return EXIT_OK


def _subject_params(path: Path | None):
    """The limb parameters of ``--subject`` (the paper's without one)."""
    from limbmodel.model.params import PAPER
    from limbmodel.model.subject import read_subject

    return PAPER if path is None else read_subject(path)


def _model_command(args: argparse.Namespace) -> int:
    """``model``: print the subject's masses (kg) and bone lengths (mm); write its URDF with --urdf."""
    from limbmodel.errors import ResultsExistError
    from limbmodel.io.atomic import atomic_write_text
    from limbmodel.model.urdf import build_urdf

    params = _subject_params(args.subject)
    if args.urdf is not None and args.urdf.exists() and not args.overwrite:
        raise ResultsExistError(f"'{args.urdf}' exists; pass --overwrite to replace it")
    lengths = params.segment_lengths_m
    print(f"subject: {args.subject if args.subject is not None else 'the paper (Chiou et al. 2018)'}")
    print(f"body mass: {params.operator_mass_kg:.6g} kg")
    print(f"humerus (m2): {params.m2_kg:.6g} kg, length |r3_AB| {lengths['humerus'] * 1e3:.6g} mm")
    print(f"radius (m3): {params.m3_kg:.6g} kg, length |r7_BE| {lengths['radius'] * 1e3:.6g} mm")
    print(f"ulna (m4): {params.m4_kg:.6g} kg, length |r15_CD| {lengths['ulna'] * 1e3:.6g} mm")
    print(f"gravity: {params.gravity_m_s2:.6g} m/s^2")
    if args.urdf is not None:
        atomic_write_text(args.urdf, build_urdf(params))
        print(f"wrote {args.urdf}", file=sys.stderr)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``limbmodel`` command; returns the exit code (see the module docstring)."""
    interrupt = InterruptGuard()
    args = None
    warning_filters = None
    try:
        try:
            args = get_argument_parser().parse_args(_attach_negative_values(sys.argv[1:] if argv is None else argv))
        except SystemExit as e:  # --help, or a usage error argparse has already printed
            return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
        warning_filters = route_warnings(quiet=getattr(args, "quiet", False))
        if args.command == "model":
            return _model_command(args)
        if args.command == "view":  # the live viewer serves until Ctrl-C, handled inside
            interrupt.restore()
            interrupt.check()
            from limbmodel.viz.meshcat_view import view_trial

            progress = StderrProgress(quiet=args.quiet)
            failed = view_trial(
                args.trial, args.html, args.fps, args.forces, args.overwrite, args.quiet, progress,
                params=_subject_params(args.subject), max_frames=args.max_frames, muscles=args.muscles,
                inputs=args.inputs,
            )  # fmt: skip
            return EXIT_FRAMES_FAILED if failed and args.html is not None else EXIT_OK
        if args.command == "export-opensim":
            return _export_opensim_command(args, interrupt)
        command_line = list(sys.argv) if argv is None else ["limbmodel", *map(str, argv)]
        if args.command == "batch":
            return _batch_command(args, interrupt, command_line)
        return _analyze_command(args, interrupt, command_line)
    except OutputBusyError as e:
        print(f"limbmodel: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OutputError as e:
        print(f"limbmodel: error: {e}; previous results untouched", file=sys.stderr)
        return EXIT_OUTPUT_FAILED
    except LimbModelError as e:
        print(f"limbmodel: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as e:
        signum = e.signum if isinstance(e, Interrupted) else signal.SIGINT
        name = signal.Signals(signum).name
        state = "the new results are in place" if interrupt.committed else "previous results untouched"
        if getattr(args, "command", None) == "batch":  # trial folders are committed one by one
            state = "trial folders finished before it hold their new sets; the others and summary.csv are untouched"
        print(f"\nlimbmodel: interrupted by {name}; {state}", file=sys.stderr)
        return 128 + signum
    except Exception as e:
        if getattr(args, "debug", False):
            traceback.print_exc()
        hint = "" if getattr(args, "debug", False) else "; run again with --debug for the traceback"
        print(f"limbmodel: internal error: {type(e).__name__}: {e}{hint}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    finally:
        if warning_filters is not None:
            warning_filters.__exit__(None, None, None)
        interrupt.restore()


if __name__ == "__main__":
    sys.exit(main())
