"""The report's muscle-driven additions: the activation figure and the peak joint contact forces."""

from __future__ import annotations

import pytest

import limbmodel
from limbmodel.io.demo import demo_trial_path
from limbmodel.pipeline import analyze, write_results
from limbmodel.report.markdown import render_report
from limbmodel.report.plots import plot_activations


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    lines = demo_trial_path().read_text().splitlines()[:61]
    path = tmp_path_factory.mktemp("trial") / "short.csv"
    path.write_text("\n".join(lines) + "\n")
    return analyze(limbmodel.read_trial(path), load_scales=(1.0, 2.0), muscles="default")


def test_report_has_the_muscle_section_and_contact_force_peaks(result):
    text = render_report(result)
    assert "## Muscle-driven analysis (static optimization)" in text
    assert "### Peak joint contact forces" in text
    assert "k = 2: 60/60 frames ok" in text
    assert "muscle_activations.png" in text


def test_activation_figure_and_files(result, tmp_path):
    fig = plot_activations(result.muscles[1.0])
    assert len(fig.axes[0].lines) == len(result.muscles[1.0].muscle_names)
    write_results(result, tmp_path / "out", figures=True)
    written = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"muscle_activations.png", "muscles.csv", "forces_muscle_driven_k2.csv"} <= written


def test_analysis_dataframe_and_repr_include_the_muscles(result):
    df = result.to_dataframe()
    assert "muscles" in df.columns.get_level_values(0)
    assert "forces_muscle_driven_k2" in df.columns.get_level_values(0)
    assert df["muscles"]["BRA_activation"].notna().all()
    assert "muscles[2]: MuscleDrivenResult(" in repr(result)
