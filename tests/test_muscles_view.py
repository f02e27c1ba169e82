"""``view --muscles``: the muscle paths in the MeshCat animation, coloured by activation band."""

from __future__ import annotations

import numpy as np
import pytest

from limbmodel.viz.muscle_paths import ACTIVATION_LEVELS, MusclePaths, legend, level


def test_activation_bands():
    assert level(0.0) == 0 and level(0.049) == 0 and level(0.05) == 1 and level(0.2) == 2 and level(0.9) == 3
    assert level(float("nan")) == -1
    assert [c for c, _ in legend(MusclePaths(np.zeros((1, 2, 3)), *([np.zeros(1, int)] * 3), np.zeros((1, 1))))] == [
        c for _, c in ACTIVATION_LEVELS
    ]
    assert legend(None) == []


def test_view_html_draws_the_muscles(tmp_path):
    pytest.importorskip("meshcat", exc_type=ImportError)
    from limbmodel import cli

    out = tmp_path / "view.html"
    assert cli.main(["view", "--html", str(out), "--muscles", "--max-frames", "20", "--quiet"]) == 0
    text = out.read_text()
    assert "muscle activation 0.3–1" in text  # the legend
