"""Tests of the NGSIM measurement model (trafficval.measurement)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trafficval.config import FRAME_S
from trafficval.measurement import (
    NGSIM,
    MeasurementModel,
    NoiseProcess,
    _us101_slices,
    apply_noise,
    estimate_noise,
    residual_moments,
)

DATA_DIR = Path(__file__).parent / "data" / "ngsim"
V_MIN_MPS, V_MAX_MPS = 2.8, 24.4  # simulator speed bounds
STEP_FRAMES = 10  # 1 s decision steps


def clean_tracks(rng: np.random.Generator, n_tracks: int, duration_s: float) -> pd.DataFrame:
    """Piecewise-constant-acceleration tracks (1 s steps), the simulator's kind of motion.

    Accelerations per step: maintain N(0, 0.075) (3/7), accelerate / decelerate
    U[0.5, 2.5] (1/7 each), hard +-(3.5 + |N(0, 0.3)|) (1/7 each), limited so the
    speed stays in the simulator's bounds.
    """
    steps = int(duration_s)
    shape = (n_tracks, steps)
    cat = rng.choice(5, size=shape, p=[3 / 7, 1 / 7, 1 / 7, 1 / 7, 1 / 7])
    hard = 3.5 + np.abs(rng.normal(0.0, 0.3, shape))
    mild = rng.uniform(0.5, 2.5, shape)
    acc = np.select(
        [cat == 0, cat == 1, cat == 2, cat == 3],
        [rng.normal(0.0, 0.075, shape), mild, -mild, hard],
        -hard,
    )
    v = np.empty((n_tracks, steps + 1))
    v[:, 0] = rng.uniform(8.0, 20.0, n_tracks)
    for s in range(steps):  # a loop over steps, to apply the speed bounds
        acc[:, s] = np.clip(acc[:, s], V_MIN_MPS - v[:, s], V_MAX_MPS - v[:, s])
        v[:, s + 1] = v[:, s] + acc[:, s]
    y_step = np.concatenate(
        [np.zeros((n_tracks, 1)), np.cumsum(v[:, :-1] + 0.5 * acc, axis=1)], axis=1
    )
    n_frames = steps * STEP_FRAMES
    k = np.arange(n_frames) // STEP_FRAMES
    tau = (np.arange(n_frames) % STEP_FRAMES) * FRAME_S
    vv = v[:, k] + acc[:, k] * tau
    yy = 100.0 + y_step[:, k] + v[:, k] * tau + 0.5 * acc[:, k] * tau**2
    frames = np.arange(n_frames) + 1
    return pd.DataFrame(
        {
            "location": pd.Categorical(["synthetic"] * (n_tracks * n_frames)),
            "period": pd.Categorical(["p"] * (n_tracks * n_frames)),
            "vehicle_id": np.repeat(np.arange(1, n_tracks + 1, dtype=np.int64), n_frames),
            "frame": np.tile(frames.astype(np.int64), n_tracks),
            "y_m": yy.ravel(),
            "v_mps": vv.ravel(),
            "a_mps2": acc[:, k].ravel(),
        }
    )


@pytest.fixture(scope="module")
def clean() -> pd.DataFrame:
    return clean_tracks(np.random.default_rng(20240601), n_tracks=500, duration_s=50)


@pytest.fixture(scope="module")
def us101() -> pd.DataFrame:
    return _us101_slices(DATA_DIR)


OTHER = MeasurementModel(
    position=NoiseProcess(sd=0.15, corr_s=0.15),
    speed=NoiseProcess(sd=0.6, corr_s=0.35),
    source="test",
)

ROUND_TRIP_REL_TOL = 0.10


@pytest.mark.parametrize("model", [NGSIM, OTHER], ids=["ngsim", "other"])
def test_round_trip_recovers_the_model(clean: pd.DataFrame, model: MeasurementModel) -> None:
    """Clean motion + noise -> estimate (clean-motion residuals subtracted) within 10 %."""
    noisy = apply_noise(clean, model, np.random.default_rng(7))
    est = estimate_noise(noisy, motion=residual_moments(clean))
    for name in ("position", "speed"):
        got, want = getattr(est.model, name), getattr(model, name)
        assert got.sd == pytest.approx(want.sd, rel=ROUND_TRIP_REL_TOL), name
        assert got.corr_s == pytest.approx(want.corr_s, rel=ROUND_TRIP_REL_TOL), name
    assert est.n_frames == 500 * (500 - 20)


def test_clean_motion_bias_is_what_is_subtracted(clean: pd.DataFrame) -> None:
    """Without subtraction the clean motion biases the estimate (speed most: its kinks
    add weakly correlated residuals, read as shorter-correlated, smaller noise)."""
    noisy = apply_noise(clean, NGSIM, np.random.default_rng(7))
    biased = estimate_noise(noisy).model
    assert biased.speed.sd < NGSIM.speed.sd * 0.9
    assert biased.speed.corr_s < NGSIM.speed.corr_s * 0.9
    assert biased.position.sd == pytest.approx(NGSIM.position.sd, rel=0.1)
    motion = residual_moments(clean)
    noise_res = residual_moments(noisy)
    # at the default fit, clean motion is a minority of the residual variance
    assert motion.position.acov[0] < 0.25 * noise_res.position.acov[0]
    assert motion.speed.acov[0] < 0.5 * noise_res.speed.acov[0]


def test_ngsim_constant_is_the_estimate_on_the_real_slices(us101: pd.DataFrame) -> None:
    est = estimate_noise(us101)
    assert est.n_frames == 34_408
    for name in ("position", "speed"):
        got, want = getattr(est.model, name), getattr(NGSIM, name)
        assert got.sd == pytest.approx(want.sd, rel=0.02), name
        assert got.corr_s == pytest.approx(want.corr_s, rel=0.02), name
    # the family fits the lag-2 autocorrelation it was not fitted to
    assert est.predicted_lag2[0] == pytest.approx(est.residuals.position.lag2, abs=0.06)
    assert est.predicted_lag2[1] == pytest.approx(est.residuals.speed.lag2, abs=0.06)


def test_noise_is_reproducible_and_independent_between_tracks(clean: pd.DataFrame) -> None:
    small = clean[clean["vehicle_id"] <= 200].reset_index(drop=True)
    a = apply_noise(small, OTHER, np.random.default_rng(3))
    b = apply_noise(small, OTHER, np.random.default_rng(3))
    c = apply_noise(small, OTHER, np.random.default_rng(4))
    assert a.equals(b)
    assert not np.allclose(a["y_m"], c["y_m"])
    n = (a["v_mps"] - small["v_mps"]).to_numpy().reshape(200, -1)
    # last frame of track i against first frame of track i+1: adjacent in the table
    r_boundary = np.corrcoef(n[:-1, -1], n[1:, 0])[0, 1]
    r_same = np.corrcoef(n[:, 0], n[:, 1])[0, 1]
    assert abs(r_boundary) < 0.2  # 199 pairs: sd of r ~ 0.07
    assert r_same > 0.8  # within a track, 0.1 s apart
    # different tracks at the same time index are independent too
    assert abs(np.corrcoef(n[:-1, 5], n[1:, 5])[0, 1]) < 0.2


def test_frame_gap_starts_an_independent_segment() -> None:
    df = pd.DataFrame(
        {
            "location": pd.Categorical(["a"] * 4),
            "period": pd.Categorical(["p"] * 4),
            "vehicle_id": np.array([1, 1, 1, 1], dtype=np.int64),
            "frame": np.array([1, 2, 10, 11], dtype=np.int64),
            "y_m": np.zeros(4),
            "v_mps": np.full(4, 10.0),
            "a_mps2": np.zeros(4),
        }
    )
    out = apply_noise(df, NGSIM, np.random.default_rng(0))
    assert np.all(np.isfinite(out[["y_m", "v_mps", "a_mps2"]].to_numpy()))
    dv = out["v_mps"].to_numpy() - 10.0
    # acceleration is the derivative of the speed change within each 2-frame segment
    np.testing.assert_allclose(out["a_mps2"].to_numpy()[:2], (dv[1] - dv[0]) / FRAME_S)
    np.testing.assert_allclose(out["a_mps2"].to_numpy()[2:], (dv[3] - dv[2]) / FRAME_S)


def test_zero_noise_is_identity(clean: pd.DataFrame) -> None:
    zero = replace(NGSIM, position=NoiseProcess(0.0, 0.3), speed=NoiseProcess(0.0, 0.3))
    out = apply_noise(clean, zero, np.random.default_rng(1))
    assert out.equals(clean)
    assert out is not clean


def test_speeds_stay_nonnegative_and_acceleration_follows() -> None:
    df = clean_tracks(np.random.default_rng(5), n_tracks=5, duration_s=10)
    df["v_mps"] = 0.05
    df["a_mps2"] = 0.0
    out = apply_noise(df, NGSIM, np.random.default_rng(2))
    assert (out["v_mps"] >= 0).all()
    assert (out["v_mps"] == 0).any()
    v = out["v_mps"].to_numpy().reshape(5, -1)
    np.testing.assert_allclose(
        out["a_mps2"].to_numpy().reshape(5, -1)[:, 1:-1], (v[:, 2:] - v[:, :-2]) / (2 * FRAME_S)
    )


def test_noise_has_the_model_sd_and_correlation(clean: pd.DataFrame) -> None:
    out = apply_noise(clean, OTHER, np.random.default_rng(11))
    e = (out["y_m"] - clean["y_m"]).to_numpy().reshape(500, -1)
    assert e.std() == pytest.approx(0.15, rel=0.03)
    rho1 = np.mean(e[:, 1:] * e[:, :-1]) / np.mean(e * e)
    assert rho1 == pytest.approx(np.exp(-0.5 * (FRAME_S / 0.15) ** 2), abs=0.02)


def _tiny() -> pd.DataFrame:
    return clean_tracks(np.random.default_rng(0), n_tracks=3, duration_s=20)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.drop(columns="v_mps"), "lacks column"),
        (lambda d: d.drop(columns="vehicle_id"), "lacks column"),
        (lambda d: d.assign(y_m=np.where(np.arange(len(d)) == 7, np.nan, d["y_m"])), "y_m has 1"),
        (lambda d: d.iloc[::-1].reset_index(drop=True), "do not increase"),
        (lambda d: d.iloc[np.r_[0:100, 300:400, 100:300, 400 : len(d)]], "not grouped"),
        (lambda d: d[d["frame"] <= 30], "too few usable frames"),
        (lambda d: d[(d["frame"] % 20) < 15], "too few usable frames"),
    ],
)
def test_estimate_noise_rejects_bad_tables(mutate, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        estimate_noise(mutate(_tiny()))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"window_frames": 20}, "odd"),
        ({"window_frames": 3}, ">= 5"),
        ({"order": 19}, "order must be in"),
        ({"order": -1}, "order must be in"),
        ({"window_frames": 21.0}, "integer"),
    ],
)
def test_estimate_noise_rejects_bad_fits(kwargs, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        estimate_noise(_tiny(), **kwargs)


def test_estimate_noise_rejects_mismatched_motion_and_no_noise() -> None:
    df = _tiny()
    with pytest.raises(ValueError, match="motion moments are of a 25-frame"):
        estimate_noise(df, motion=residual_moments(df, window_frames=25))
    with pytest.raises(ValueError, match="no residual variance left"):
        estimate_noise(df, motion=residual_moments(df))


def test_invalid_processes_and_inputs() -> None:
    with pytest.raises(ValueError, match="sd must be finite"):
        NoiseProcess(sd=-0.1, corr_s=0.2)
    with pytest.raises(ValueError, match="corr_s must be finite"):
        NoiseProcess(sd=0.1, corr_s=float("nan"))
    with pytest.raises(ValueError, match="lacks column"):
        apply_noise(_tiny().drop(columns="y_m"), NGSIM, np.random.default_rng(0))
    with pytest.raises(ValueError, match="MeasurementModel"):
        apply_noise(_tiny(), NGSIM.position, np.random.default_rng(0))  # type: ignore[arg-type]
