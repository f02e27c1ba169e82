"""The paper's figures (matplotlib) and a trial's report.md."""

from limbmodel.report.markdown import render_report, write_figures_and_report
from limbmodel.report.plots import plot_comparison, plot_displacement, plot_wrench, plot_wrist_path

__all__ = [
    "plot_comparison",
    "plot_displacement",
    "plot_wrench",
    "plot_wrist_path",
    "render_report",
    "write_figures_and_report",
]
