"""LimbParameters compare by their numbers (field by field), so code need not rely on ``is PAPER``."""

import dataclasses

import numpy as np
import pytest

from limbmodel import PAPER, LimbParameters


def test_equal_numbers_are_equal_parameters():
    assert LimbParameters() == PAPER
    assert LimbParameters() == LimbParameters()
    assert dataclasses.replace(PAPER, r3_AB=PAPER.r3_AB.copy()) == PAPER


@pytest.mark.parametrize(
    "change",
    [{"operator_mass_kg": 62.0}, {"gravity_m_s2": 9.8}, {"r7_BE": PAPER.r7_BE + np.array([0.0, 0.0, 1e-9])}],
)
def test_any_different_number_makes_different_parameters(change):
    other = dataclasses.replace(PAPER, **change)
    assert other != PAPER


def test_parameters_stay_unhashable_and_never_equal_other_types():
    with pytest.raises(TypeError):
        hash(PAPER)
    assert PAPER != "paper" and PAPER != None  # noqa: E711
