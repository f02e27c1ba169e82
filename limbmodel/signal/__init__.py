"""Signal conditioning of a trial before its analysis: r1z jitter, missing values, spikes, gaps, low-pass.

:func:`condition` is the stage (:mod:`limbmodel.signal.conditioning`); the filter and Winter's residual
analysis are in :mod:`limbmodel.signal.filters`, the Hampel spike test in :mod:`limbmodel.signal.spikes`.
docs/conditioning.md describes all of it.
"""

from __future__ import annotations

from limbmodel.signal.conditioning import ConditioningOptions, ConditioningRecord, condition

__all__ = ["ConditioningOptions", "ConditioningRecord", "condition"]
