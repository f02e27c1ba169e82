"""The hint a dynamic analysis of unfiltered inputs prints: the noise its accelerations carry.

The input accelerations are the second derivative of a not-a-knot cubic spline through the samples
(:mod:`limbmodel.physics.rates`). At the samples, that derivative turns white noise of standard
deviation σ into noise of standard deviation :data:`SPLINE_ACCELERATION_GAIN` σ / Δt² (6 σ / Δt²:
the spline's second derivatives solve (M[i-1] + 4 M[i] + M[i+1]) / 6 = Δ²x[i] / Δt²). σ is the
input's white-noise level estimated from its 4th differences (:func:`limbmodel.signal.spikes.noise_level`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from limbmodel.names import TRANSLATIONS
from limbmodel.signal.spikes import noise_level

if TYPE_CHECKING:
    from limbmodel.pipeline import TrialAnalysis

SPLINE_ACCELERATION_GAIN = 6.0
"""Standard deviation of the spline's second derivative at the samples per unit white noise, × Δt²."""

NOISE_SHARE_HINTED = 0.05
"""The hint fires when the noise of an input's acceleration is above this share of the acceleration's RMS."""

_LENGTH_UNITS = ("mm", "m/s²", 1e3)
_ANGLE_UNITS = ("deg", "rad/s²", np.degrees(1.0))


def acceleration_noise(t_s: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(white-noise level of ``x`` (n,), in its unit; the noise it puts into the spline's accelerations, per s²)."""
    x = np.asarray(x, dtype=float)
    good = np.isfinite(x)
    if good.sum() < 5:
        return 0.0, 0.0
    sigma = noise_level(x[good])
    dt = float(np.median(np.diff(np.asarray(t_s, dtype=float))))
    return sigma, SPLINE_ACCELERATION_GAIN * sigma / dt**2


def rates_noise_hint(result: TrialAnalysis) -> list[str]:
    """One hint (or none) for a dynamic analysis whose inputs were not low-passed: the estimated noise in the
    input accelerations, where it exceeds :data:`NOISE_SHARE_HINTED` of their RMS."""
    rates = result.rates
    if rates is None or rates.lowpass_hz is not None or len(rates) < 5:
        return []
    trial = result.trial
    parts = []
    for j, name in enumerate(trial.input_names):
        sigma, noise = acceleration_noise(trial.t_s, trial.inputs[:, j])
        accel = rates[name][1]
        accel = accel[np.isfinite(accel)]
        rms = float(np.sqrt(np.mean(accel**2))) if accel.size else 0.0
        if noise > NOISE_SHARE_HINTED * rms and noise > 0:
            unit, per_s2, scale = _LENGTH_UNITS if name in TRANSLATIONS else _ANGLE_UNITS
            parts.append(f"{name} (noise {sigma * scale:.2g} {unit}: ±{noise:.2g} {per_s2}, RMS {rms:.2g})")
    if not parts:
        return []
    return [
        "--dynamics differentiates unfiltered inputs twice; the estimated noise in the accelerations is "
        + "; ".join(parts)
        + ". Filter it with --lowpass-hz auto (or a cut-off in Hz); --lowpass-hz none keeps the inputs as they are "
        "without this hint"
    ]
