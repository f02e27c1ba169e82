"""Trials with a known truth for the signal-conditioning tests: clean ones, and the same with sensor noise,
spikes, gaps, unit slips and r1z jitter added with fixed seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

import limbmodel
from limbmodel.io.trial import Trial

NOISE = {"r1_m": 0.3e-3, "theta11_rad": np.radians(0.2), "Fd_N": 0.2, "Td7_Nm": 0.01}
"""White sensor noise of a lab recording (standard deviations, SI): the issue's levels."""


def demo() -> Trial:
    """The bundled demo trial (100 Hz)."""
    return limbmodel.read_trial(limbmodel.demo_trial_path())


def resampled(trial: Trial, fs_hz: float) -> Trial:
    """``trial`` resampled at ``fs_hz`` by a cubic spline through its samples."""
    from scipy.interpolate import CubicSpline

    t = np.arange(trial.t_s[0], trial.t_s[-1], 1.0 / fs_hz)

    def at(x: np.ndarray) -> np.ndarray:
        return CubicSpline(trial.t_s, x, axis=0)(t)

    return dataclasses.replace(
        trial, path=None, t_s=t, r1_m=at(trial.r1_m), theta11_rad=at(trial.theta11_rad), Fd_N=at(trial.Fd_N),
        Td7_Nm=at(trial.Td7_Nm), units={},
    )  # fmt: skip


def synthetic(fs_hz: float = 100.0, seconds: float = 6.0) -> Trial:
    """A smooth reach (r1x, r1y ±40 mm, θ11 ±15° about the demo's start, below 1.5 Hz) with smooth loads."""
    t = np.arange(0.0, seconds, 1.0 / fs_hz)
    w = 2 * np.pi * t
    r1 = np.column_stack([0.279 + 0.04 * np.sin(0.4 * w), 0.301 + 0.03 * np.sin(0.7 * w + 0.5), np.zeros_like(t)])
    theta = np.radians(-93.5 + 12.0 * np.sin(0.25 * w) + 3 * np.sin(1.3 * w))  # clear of the singular -69°
    fd = np.column_stack([2 * np.sin(0.5 * w), 1.5 + np.cos(0.3 * w), 10.791 + 3 * np.sin(0.9 * w)])
    td = np.column_stack([0.1 * np.sin(0.6 * w), 0.05 * np.cos(0.2 * w), 0.2 * np.sin(1.1 * w)])
    return Trial(None, t, r1, theta, fd, td)


def noisy(trial: Trial, seed: int, scale: float = 1.0) -> Trial:
    """``trial`` with white noise at :data:`NOISE` × ``scale`` on r1x, r1y, θ11, F_d and T_d (not on r1z)."""
    rng = np.random.default_rng(seed)
    n = len(trial)
    r1 = np.array(trial.r1_m, dtype=float)
    r1[:, :2] += rng.normal(0.0, scale * NOISE["r1_m"], (n, 2))
    return dataclasses.replace(
        trial, r1_m=r1, theta11_rad=trial.theta11_rad + rng.normal(0.0, scale * NOISE["theta11_rad"], n),
        Fd_N=trial.Fd_N + rng.normal(0.0, scale * NOISE["Fd_N"], (n, 3)),
        Td7_Nm=trial.Td7_Nm + rng.normal(0.0, scale * NOISE["Td7_Nm"], (n, 3)),
    )  # fmt: skip


def channels(trial: Trial) -> np.ndarray:
    """(N, 9) r1x, r1y, θ11, F_d, T_d, SI (a copy)."""
    return np.column_stack([trial.r1_m[:, :2], trial.theta11_rad, trial.Fd_N, trial.Td7_Nm])


def with_channels(trial: Trial, x: np.ndarray) -> Trial:
    """``trial`` with its 9 channels replaced by ``x`` (N, 9)."""
    r1 = np.column_stack([x[:, 0], x[:, 1], trial.r1_m[:, 2]])
    return dataclasses.replace(trial, r1_m=r1, theta11_rad=x[:, 2], Fd_N=x[:, 3:6], Td7_Nm=x[:, 6:9])


def write_csv(trial: Trial, path: Path, blank: tuple[int, str] | None = None, theta_unit: str = "deg") -> Path:
    """``trial`` as a trial CSV (mm, ``theta_unit``, N, N·m); ``blank`` = (row from 0, column) left empty."""
    names = ["t_s", "r1x_mm", "r1y_mm", "r1z_mm", f"theta11_{theta_unit}", "Fdx_N", "Fdy_N", "Fdz_N", "Tdx_Nm",
             "Tdy_Nm", "Tdz_Nm"]  # fmt: skip
    theta = np.degrees(trial.theta11_rad) if theta_unit == "deg" else trial.theta11_rad
    a = np.column_stack([trial.t_s, trial.r1_m * 1e3, theta, trial.Fd_N, trial.Td7_Nm])
    lines = [",".join(names)]
    for i, row in enumerate(a):
        cells = [repr(float(v)) for v in row]
        if blank is not None and blank[0] == i:
            cells[names.index(blank[1])] = ""
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path
