"""Signal conditioning (limbmodel.signal): spikes, missing values, gaps, r1z jitter, the filter and its cut-off.

Every trial has a known truth: a clean one (the demo, the demo resampled at 200 Hz, a synthetic reach), and the
same with white sensor noise, spikes, gaps and jitter added with fixed seeds (tests/signal_trials.py).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import signal_trials as st

from limbmodel import InvalidParameterError, TrialFormatError, analyze, read_trial
from limbmodel.model.kernel import kernel_module
from limbmodel.signal import ConditioningOptions, condition
from limbmodel.signal.conditioning import CHANNELS
from limbmodel.signal.filters import residual_cutoff, validate_cutoff
from limbmodel.signal.hints import SPLINE_ACCELERATION_GAIN, acceleration_noise
from limbmodel.signal.spikes import hampel, noise_level
from limbmodel.status import STATUS_MEANINGS, Status

CPP = Path(__file__).resolve().parents[1] / "cpp"


@pytest.fixture(scope="module")
def clean_trials():
    demo = st.demo()
    return {"demo": demo, "demo_200hz": st.resampled(demo, 200.0), "synthetic": st.synthetic(),
            "synthetic_50hz": st.synthetic(50.0)}  # fmt: skip


def _flags(trial) -> dict[str, list[int]]:
    return {c: v.tolist() for c, v in condition(trial)[1].spikes.items() if v.size}


# --- spikes ---------------------------------------------------------------------------------------------


def test_clean_trials_raise_no_spike_flag(clean_trials):
    for name, trial in clean_trials.items():
        assert _flags(trial) == {}, name


@pytest.mark.parametrize("seed", range(6))
def test_noisy_trials_raise_no_spike_flag(clean_trials, seed):
    """White noise at the issue's levels (and twice them) is not a spike, whatever the seed."""
    for name, trial in clean_trials.items():
        for scale in (1.0, 2.0):
            assert _flags(st.noisy(trial, seed, scale)) == {}, (name, scale)


@pytest.mark.parametrize("seed", range(4))
def test_every_injected_spike_is_flagged_and_nothing_else(clean_trials, seed):
    rng = np.random.default_rng(100 + seed)
    sigma = np.array([st.NOISE["r1_m"]] * 2 + [st.NOISE["theta11_rad"]] + [st.NOISE["Fd_N"]] * 3
                     + [st.NOISE["Td7_Nm"]] * 3)  # fmt: skip
    for name, trial in clean_trials.items():
        if name.endswith("50hz"):  # 11 samples span 0.2 s there: the movement's curvature hides 12 noise levels
            continue
        noisy = st.noisy(trial, seed)
        x = st.channels(noisy)
        n = len(trial)
        truth: dict[str, list[int]] = {}
        for j, c in enumerate(CHANNELS):  # 3 spikes a channel, 12 to 40 noise levels, either sign, apart
            rows = np.sort(rng.choice(np.arange(10, n - 10, 25), 3, replace=False))
            x[rows, j] += rng.choice([-1, 1], 3) * rng.uniform(12, 40, 3) * sigma[j]
            truth[c] = rows.tolist()
        assert _flags(st.with_channels(noisy, x)) == truth, name


def test_the_issues_glitches_are_flagged(clean_trials):
    """r1y at 0 for 3 samples, r1x +200 mm, θ11 = 0, Fdz = 1000 N: each flagged, in the noisy demo too."""
    for trial in (clean_trials["demo"], st.noisy(clean_trials["demo"], 7)):
        x = st.channels(trial)
        x[100:103, 1] = 0.0
        x[300, 0] += 0.2
        x[500, 2] = 0.0
        x[700, 5] = 1000.0
        assert _flags(st.with_channels(trial, x)) == {"r1x": [300], "r1y": [100, 101, 102], "theta11": [500],
                                                      "Fdz": [700]}  # fmt: skip


def test_spikes_at_the_ends_and_on_a_constant_channel_are_flagged():
    x = np.column_stack([np.linspace(0, 1, 50), np.zeros(50)])
    x[0, 0], x[-1, 0], x[20, 1] = 0.5, 0.2, 5.0
    assert np.argwhere(hampel(x)).tolist() == [[0, 0], [20, 1], [49, 0]]


def test_hampel_equals_the_plain_definition():
    """The vectorised test equals the module docstring's, written sample by sample."""
    rng = np.random.default_rng(3)
    t = np.arange(600) * 0.01
    x = np.column_stack([np.sin(2 * np.pi * 1.3 * t), np.round(np.sin(t), 2), np.sin(t) + rng.normal(0, 0.01, 600),
                         np.cumsum(rng.random(600))])  # fmt: skip
    x[rng.integers(0, 600, 12), rng.integers(0, 4, 12)] += rng.normal(0, 1.0, 12)
    k = 3.0
    from limbmodel.signal.spikes import HALF_WINDOW, MAD_TO_SIGMA, resolution

    h = HALF_WINDOW
    expected = np.zeros_like(x, dtype=bool)
    for j in range(x.shape[1]):
        floor = max(noise_level(x[:, j]), resolution(x[:, j]))
        for i in range(len(x)):
            s = min(max(i - h, 0), len(x) - 2 * h - 1)
            w = x[s : s + 2 * h + 1, j]
            if s == i - h and (np.all(np.diff(w) >= 0) or np.all(np.diff(w) <= 0)):
                continue  # a monotone neighbourhood
            if s == i - h and np.sum(np.abs(w - x[i, j]) <= k * floor) > h:
                continue  # most of it within k floors
            slope = (np.median(w[h + 1 :]) - np.median(w[:h])) / (h + 1)
            for y in (w, w - slope * (np.arange(s, s + 2 * h + 1) - i)):
                m = np.median(y)
                scale = max(MAD_TO_SIGMA * np.median(np.abs(y - m)), floor)
                expected[i, j] |= abs(x[i, j] - m) > k * scale * (1 + abs(i - s - h) / 2)
    np.testing.assert_array_equal(hampel(x, k), expected)
    assert expected.sum() >= 8


def test_noise_level_estimates_white_noise_beside_a_movement():
    t = np.arange(4000) * 0.01
    x = 0.05 * np.sin(2 * np.pi * 0.8 * t) + np.random.default_rng(0).normal(0, 3e-4, t.size)
    assert noise_level(x) == pytest.approx(3e-4, rel=0.05)


# --- the analysis around flagged frames ------------------------------------------------------------------


@pytest.fixture(scope="module")
def spiky(clean_trials):
    """The clean demo with an r1x spike at 300, a 3-sample r1y dropout at 100, Fdz = 1000 N at 700, a missing
    θ11 at 400 and a missing Tdy at 600, and its analysis beside the clean one's."""
    clean = clean_trials["demo"]
    x = st.channels(clean)
    x[300, 0] += 0.2
    x[100:103, 1] = 0.0
    x[700, 5] = 1000.0
    x[400, 2] = np.nan
    x[600, 7] = np.nan
    trial = st.with_channels(clean, x)
    return trial, analyze(clean), analyze(trial)


def test_flagged_frames_get_their_status_in_the_files_they_feed(spiky):
    _, _, r = spiky
    m, three, multi = r.motion, r.three[1.0], r.multi[1.0]
    for rows, status in (([100, 101, 102, 300], Status.INPUT_SPIKE), ([400], Status.MISSING_INPUT)):
        assert (m.status[rows] == status).all() and np.isnan(m.q[rows]).all()
        assert (three.status[rows] == status).all() and (multi.status[rows] == status).all()
    for row, status in ((700, Status.INPUT_SPIKE), (600, Status.MISSING_INPUT)):  # a load: the forces only
        assert m.status[row] == Status.OK and np.isfinite(m.q[row]).all()
        assert three.status[row] == status and multi.status[row] == status
        assert np.isnan(multi.wrenches.force_N["12"][row]).all()


def test_frames_away_from_a_flag_equal_the_clean_trials(spiky):
    """The continuation steps over the flagged frames: every other frame is the clean analysis's."""
    _, clean, r = spiky
    other = np.ones(len(clean.motion), bool)
    other[[100, 101, 102, 300, 400, 600, 700]] = False
    assert (r.motion.status[other] == clean.motion.status[other]).all()
    np.testing.assert_allclose(r.motion.q[other], clean.motion.q[other], atol=1e-9)
    for j in ("12", "42"):
        np.testing.assert_allclose(r.multi[1.0].wrenches.force_N[j][other], clean.multi[1.0].wrenches.force_N[j][other],
                                   atol=1e-6)  # fmt: skip


def test_fill_gaps_bridges_short_runs_with_numbers_close_to_the_truth(spiky):
    trial, clean, _ = spiky
    r = analyze(trial, fill_gaps=3, dynamics=True)
    bridged = [100, 101, 102, 300, 400]
    assert (r.motion.status[bridged] == Status.INTERPOLATED).all()
    assert (r.multi[1.0].status[[600, 700]] == Status.INTERPOLATED).all() and r.motion.status[700] == Status.OK
    np.testing.assert_allclose(r.motion.q[bridged], clean.motion.q[bridged], atol=1e-5)  # rad, m
    assert r.failed_frames(singular_is_failure=False) == 0  # interpolated frames hold numbers
    assert (r.rates.status[bridged] == Status.INTERPOLATED).all()
    assert r.conditioning.counts() == {"spikes": 5, "missing": 2, "interpolated": 7}


def test_a_run_longer_than_fill_gaps_stays_flagged(spiky):
    trial, _, _ = spiky
    r = analyze(trial, fill_gaps=2)
    assert (r.motion.status[100:103] == Status.INPUT_SPIKE).all() and r.motion.status[300] == Status.INTERPOLATED


def test_rates_treat_a_flagged_frame_as_a_gap(spiky):
    trial, clean, _ = spiky
    r = analyze(trial, dynamics=True, load_scales=(1.0,))
    assert (r.rates.status[[100, 101, 102, 300, 400]] != Status.OK).all()
    assert r.rates.status[700] == Status.OK and r.multi[1.0].status[700] == Status.INPUT_SPIKE
    assert int(r.rates.ok.sum()) == len(trial) - 5


def test_missing_values_and_empty_columns(tmp_path, clean_trials):
    trial = clean_trials["synthetic"]
    path = st.write_csv(trial, tmp_path / "hole.csv", blank=(40, "Fdy_N"))
    read = read_trial(path)
    assert np.isnan(read.Fd_N[40, 1]) and np.isfinite(read.Fd_N[39:42:2]).all()
    r = analyze(read)
    assert r.multi[1.0].status[40] == Status.MISSING_INPUT and r.motion.status[40] == Status.OK
    text = path.read_text().splitlines()
    empty = [text[0]] + [",".join(c if i != 5 else "" for i, c in enumerate(line.split(","))) for line in text[1:]]
    (tmp_path / "empty.csv").write_text("\n".join(empty) + "\n")
    with pytest.raises(TrialFormatError, match="every value of the column is missing") as info:
        read_trial(tmp_path / "empty.csv")
    assert info.value.column == "Fdx_N"
    x = st.channels(trial)
    x[:, 2] = np.nan
    with pytest.raises(InvalidParameterError, match="theta11"):
        condition(st.with_channels(trial, x))


# --- r1z -------------------------------------------------------------------------------------------------


def test_r1z_jitter_within_the_tolerance_uses_the_median(tmp_path, clean_trials):
    trial = clean_trials["synthetic"]
    rng = np.random.default_rng(5)
    r1 = np.array(trial.r1_m)
    r1[:, 2] = 0.012 + rng.uniform(-0.4e-3, 0.4e-3, len(trial))
    jittered = dataclasses.replace(trial, r1_m=r1)
    conditioned, record = condition(jittered)
    assert record.r1z_m == pytest.approx(np.median(r1[:, 2])) and record.r1z_spread_m == pytest.approx(np.ptp(r1[:, 2]))
    assert (conditioned.r1_m[:, 2] == record.r1z_m).all()
    path = st.write_csv(jittered, tmp_path / "jitter.csv")
    assert read_trial(path, r1z_tolerance_m=1e-3).r1z_m == pytest.approx(record.r1z_m)
    with pytest.raises(TrialFormatError, match=r"varies by 0\.7\d+ mm .* tolerance of 0\.5 mm"):
        read_trial(path, r1z_tolerance_m=0.5e-3)


def test_an_in_memory_trial_with_a_varying_r1z_is_refused(clean_trials):
    """Issue 20: the first row's r1z was used silently."""
    trial = clean_trials["synthetic"]
    r1 = np.array(trial.r1_m)
    r1[50:, 2] = 0.01
    with pytest.raises(InvalidParameterError, match=r"r1z.*varies by 0\.01 m"):
        analyze(dataclasses.replace(trial, r1_m=r1))
    assert analyze(dataclasses.replace(trial, r1_m=r1), r1z_tolerance_m=0.02).motion.r1z_m == pytest.approx(0.01)


# --- the filter and its cut-off ---------------------------------------------------------------------------


def test_cutoff_just_below_nyquist_is_accepted_and_nyquist_refused():
    """Issue 20: --lowpass-hz 49.999 at 100 Hz was refused."""
    assert validate_cutoff(49.999, 100.0) == 49.999
    trial = st.synthetic(100.0)
    conditioned, record = condition(trial, ConditioningOptions(lowpass_hz=49.999))
    assert record.cutoff_hz["r1x"] == 49.999
    np.testing.assert_allclose(conditioned.inputs, trial.inputs, atol=1e-6)  # it passes nearly everything
    with pytest.raises(InvalidParameterError, match=r"0 < lowpass_hz < 50 Hz .*--lowpass-hz"):
        condition(trial, ConditioningOptions(lowpass_hz=50.0))


def test_a_bad_cutoff_is_refused_before_the_displacement(clean_trials):
    """Issue 15: the error came only after the displacement had run."""
    stages = []
    with pytest.raises(InvalidParameterError, match=r"--lowpass-hz"):
        analyze(clean_trials["demo"], lowpass_hz=60.0, progress=lambda s, k, n: stages.append(s))
    assert stages == []


@pytest.mark.parametrize(("fs_hz", "top_hz"), [(100.0, 1.0), (100.0, 3.0), (200.0, 3.0), (200.0, 6.0)])
def test_residual_analysis_picks_a_cutoff_near_the_signals_bandwidth(fs_hz, top_hz):
    """5 sines up to ``top_hz`` (20 mm) with 0.3 mm of white noise: Winter's cut-off lies between the
    bandwidth and 3.5 times it, and closer to the bandwidth than the noise's Nyquist."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 10.0, 1.0 / fs_hz)
    sines = zip(np.linspace(0.3, top_hz, 5), rng.random(5) * 6, strict=True)
    x = sum(0.02 * np.sin(2 * np.pi * f * t + p) for f, p in sines)
    found = float(residual_cutoff(x + rng.normal(0.0, 3e-4, t.size), fs_hz))
    assert top_hz <= found <= 3.5 * top_hz


def _rms_error(result, clean, rows) -> float:
    f = result.multi[1.0].wrenches.force_N["42"][rows] - clean.multi[1.0].wrenches.force_N["42"][rows]
    return float(np.sqrt(np.nanmean(f**2)))


def test_filtering_inputs_and_loads_beats_unfiltered_in_statics(clean_trials):
    clean = analyze(clean_trials["demo"])
    noisy = st.noisy(clean_trials["demo"], 11)
    rows = slice(50, -50)
    raw = _rms_error(analyze(noisy), clean, rows)
    filtered = analyze(noisy, lowpass_hz=6.0)
    assert filtered.conditioning.cutoff_hz == dict.fromkeys(CHANNELS, 6.0)
    err = _rms_error(filtered, clean, rows)
    assert err < 0.5 * raw and err < 0.5  # N
    auto = analyze(noisy, lowpass_hz="auto")
    assert set(auto.conditioning.residual_analysis_hz) == {"r1x", "r1y", "theta11"}
    assert _rms_error(auto, clean, rows) < raw


def test_dynamics_takes_the_rates_from_the_filtered_inputs_once(clean_trials):
    clean = analyze(clean_trials["demo"], dynamics=True)
    noisy = st.noisy(clean_trials["demo"], 12)
    rows = slice(60, -60)
    raw = _rms_error(analyze(noisy, dynamics=True), clean, rows)
    filtered = analyze(noisy, dynamics=True, lowpass_hz=6.0)
    assert filtered.rates.lowpass_hz == 6.0
    err = _rms_error(filtered, clean, rows)
    assert err < 0.05 * raw and err < 1.0  # N
    # the rates are the spline's of the filtered inputs, not filtered again
    conditioned, _ = condition(noisy, ConditioningOptions(lowpass_hz=6.0))
    from limbmodel.physics.rates import input_rates

    _, acc = input_rates(conditioned.t_s, conditioned.inputs)
    np.testing.assert_allclose(filtered.rates["r1x"][1], acc[:, 0], atol=1e-9)


def test_another_cutoff_for_the_loads_is_recorded(clean_trials):
    _, record = condition(clean_trials["synthetic"], ConditioningOptions(lowpass_hz=6.0, lowpass_loads_hz=10.0))
    assert record.cutoff_hz["r1x"] == 6.0 and record.cutoff_hz["Fdz"] == 10.0
    assert record.to_json()["cutoffs_differ"] is True


def test_acceleration_noise_matches_the_splines():
    from scipy.interpolate import CubicSpline

    t = np.arange(5000) * 0.005
    x = np.random.default_rng(2).normal(0.0, 1e-3, t.size)
    sigma, noise = acceleration_noise(t, x)
    measured = CubicSpline(t, x)(t, 2)[10:-10].std()
    assert sigma == pytest.approx(1e-3, rel=0.05) and noise == pytest.approx(measured, rel=0.08)
    assert SPLINE_ACCELERATION_GAIN == 6.0


# --- options and statuses ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "needle"),
    [({"lowpass_hz": -1}, "--lowpass-hz"), ({"lowpass_hz": "fast"}, "'auto' or 'none'"),
     ({"spike_threshold": 0}, "--spike-threshold"), ({"fill_gaps": -2}, "--fill-gaps"),
     ({"fill_gaps": 1.5}, "--fill-gaps"), ({"r1z_tolerance_m": float("nan")}, "--r1z-tolerance-mm")],
)  # fmt: skip
def test_bad_conditioning_options_are_refused(options, needle):
    with pytest.raises(InvalidParameterError, match=re.escape(needle)):
        ConditioningOptions(**options)


def test_the_kernels_status_names_are_status_values():
    """status.Status is the one source of the names: the kernel's enum (cpp/displacement.hpp) and the names it
    returns are Status values, in the enum's order."""
    names = kernel_module().STATUS_NAMES
    assert all(n in {s.value for s in Status} for n in names)
    source = (CPP / "displacement.hpp").read_text()
    enum = re.search(r"enum FrameStatus : int \{([^}]*)\}", source).group(1)
    members = [(m.split("=")[0].strip().lower(), int(m.split("=")[1])) for m in enum.split(",") if m.strip()]
    assert [name for name, _ in sorted(members, key=lambda m: m[1])] == list(names)
    assert [code for _, code in members] == list(range(len(members)))


def test_the_new_statuses_have_meanings():
    for s in (Status.INPUT_SPIKE, Status.MISSING_INPUT, Status.INTERPOLATED):
        assert STATUS_MEANINGS[s] and str(s) == s.value


def test_figures_mark_flagged_and_interpolated_frames(spiky):
    from limbmodel.report.plots import analysis_figures

    trial, _, r = spiky
    bridged = analyze(trial, fill_gaps=1)
    for result, label in ((r, "flagged input (input_spike, missing_input): left out"),
                          (bridged, "interpolated input (--fill-gaps)")):  # fmt: skip
        figures = analysis_figures(result)
        path = figures["fig13_wrist_path.png"]()
        assert label in [t.get_text() for t in path.axes[0].get_legend().get_texts()]
        wrench = figures["fig21_multi_F12.png"]()
        legends = [ax.get_legend() for ax in wrench.axes if ax.get_legend()] + list(wrench.legends)
        texts = [t.get_text() for legend in legends for t in legend.get_texts()]
        assert any("input_spike" in t or "interpolated" in t for t in texts), texts


def test_a_glitch_does_not_spread_through_the_filter_and_the_rates(clean_trials):
    """Issue 17: with --dynamics --lowpass-hz 6 one glitch spread into 80 neighbouring frames, off by up to 32 N.
    Now it is flagged, bridged for the filter only, and its neighbours stay within 0.5 N of the glitch-free run."""
    trial = st.noisy(clean_trials["demo_200hz"], 5)
    x = st.channels(trial)
    x[600, 0] += 0.2
    x[900, 5] = 1000.0
    x[1200, 2] = 0.0
    clean = analyze(trial, dynamics=True, lowpass_hz=6.0)
    glitched = analyze(st.with_channels(trial, x), dynamics=True, lowpass_hz=6.0)
    assert (glitched.multi[1.0].status[[600, 900, 1200]] == Status.INPUT_SPIKE).all()
    others = np.ones(len(trial), bool)
    others[[600, 900, 1200]] = False
    for j in ("12", "32", "42"):
        diff = glitched.multi[1.0].wrenches.force_N[j][others] - clean.multi[1.0].wrenches.force_N[j][others]
        assert np.nanmax(np.abs(diff)) < 0.5, j  # N
