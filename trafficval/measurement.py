"""A measurement model of NGSIM noise, to pass clean synthetic trajectories through.

Why. NGSIM does not record what a vehicle did, it records what a video tracker and
a smoothing step made of it: positions and speeds carry a correlated measurement
error of a few centimetres and a few tenths of a metre per second (Montanino &
Punzo 2015; Coifman & Li 2017). Simulated trajectories are exact. Any statistic
compared between the two (speed changes, gaps, accelerations) is only comparable if
the synthetic data pass through the same measurement process, so this module
estimates that process from the real slices and applies it to clean tables.

Model. Noise of position (``y_m``) and of speed (``v_mps``) are independent
stationary Gaussian processes per track segment (a run of consecutive frames),
each white noise filtered by a Gaussian kernel and scaled: two parameters, the
standard deviation ``sd`` and the correlation time ``corr_s``, defined by the
autocorrelation rho(dt) = exp(-dt^2 / (2 corr_s^2)) (exactly: the autocorrelation
of the sampled kernel of sd ``corr_s / sqrt(2)``). Estimation matches the moments
of the residuals of a Savitzky-Golay fit (variance and lag-1 autocorrelation;
lag 2 is the check) on interior frames, computed in closed form through the linear
filter ``residual = (I - H) e``. AR(1) (exponential autocorrelation) cannot reach
the residual lag-1 autocorrelation of the real data: even at phi -> 1 it gives 0.23
(0.46 with a cubic fit) against 0.68 (0.84) observed; the Gaussian family reproduces
the lag-2 value it was not fitted to within 0.05 on US-101.

Estimated numbers (:data:`NGSIM`; quartic fit over 2.1 s, 21 frames): position sd
0.066 m, correlation time 0.233 s; speed sd 0.336 m/s, correlation time 0.258 s,
from the two bundled US-101 slices (34,408 interior frames). The fit window is a
compromise: real motion that a quartic cannot follow inflates the residuals of
longer windows (the position estimate grows from 0.046 m at 1.5 s to 0.13 m at
4.1 s, speed from 0.32 to 0.43 m/s), shorter windows remove correlated noise with
the motion. Clean piecewise-constant-acceleration motion (1 s steps) leaves its own
residuals, 9 % (position) and 36 % (speed) of the real US-101 residual variance at
this window; unsubtracted they bias a round trip by +6 % (position sd) and -15 % /
-21 % (speed sd / corr_s: kinks read as short-correlated noise), so
:func:`estimate_noise` subtracts them when given their moments (``motion``); the
round trip is then within 1 %.

In the real data speed noise is not independent of position noise: NGSIM speeds
are (near) differences of the smoothed positions: the speed residual correlates
0.89 with the time derivative of the position residual, and ``v - dy/dt`` has sd
0.10 m/s on the raw US-101 tracks (0.13 m/s pooled with the CommonRoad scenes).
The independent model reproduces each column's own statistics, not their joint ones.

References
----------
.. [1] M. Montanino and V. Punzo, "Trajectory data reconstruction and
   simulation-based validation against macroscopic traffic patterns",
   Transportation Research Part B 80, 2015, pp. 82-106.
.. [2] B. Coifman and L. Li, "A critical evaluation of the Next Generation
   Simulation (NGSIM) vehicle trajectory dataset", Transportation Research
   Part B 105, 2017, pp. 362-377.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import convolve1d, correlate1d
from scipy.optimize import brentq
from scipy.signal import savgol_coeffs

from trafficval.config import FRAME_S

TRACK_COLUMNS = ("location", "period", "vehicle_id")
"""A track is one (location, period, vehicle_id)."""

NOISED_COLUMNS = ("y_m", "v_mps")
DEFAULT_WINDOW_FRAMES = 21
"""2.1 s: long enough to see noise correlated over ~0.25 s, short enough that the
quartic follows real driving (see the module docstring)."""
DEFAULT_ORDER = 4
"""Quartic (at the window centre identical to quintic): a cubic leaves 4.5 times as
much residual variance of clean piecewise-constant-acceleration motion."""
MIN_INTERIOR_FRAMES = 200
"""Fewer interior frames give moments too noisy for two parameters (the residuals
are correlated over ~1 s, so 200 frames are ~20 independent values)."""
KERNEL_HALF_WIDTH_SD = 5.0
"""Gaussian kernel truncated at 5 sd (relative weight exp(-12.5) ~ 4e-6)."""
_MAX_CORR_FRAMES_PER_WINDOW = 0.5
"""corr_s is searched up to half the window: beyond, the fit removes nearly all of
the noise (residual variance < 1e-4 sd^2) and the moments no longer identify it."""


@dataclass(frozen=True)
class NoiseProcess:
    """A stationary Gaussian noise process with a Gaussian autocorrelation.

    Parameters
    ----------
    sd : float
        Standard deviation, in the unit of the column it is added to (m for
        position, m/s for speed). 0 is no noise.
    corr_s : float
        Correlation time in seconds: autocorrelation exp(-dt^2 / (2 corr_s^2)) at a
        time lag dt. 0 is white noise.
    """

    sd: float
    corr_s: float

    def __post_init__(self) -> None:
        for name in ("sd", "corr_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"NoiseProcess.{name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class MeasurementModel:
    """Noise of position and speed, and the fit through which it was estimated.

    Parameters
    ----------
    position : NoiseProcess
        Noise of ``y_m`` (sd in m).
    speed : NoiseProcess
        Noise of ``v_mps`` (sd in m/s).
    source : str
        Where the numbers come from (data and command).
    window_frames, order : int
        The Savitzky-Golay fit whose residuals were matched (informational: the
        model itself does not depend on it, its estimate does).
    """

    position: NoiseProcess
    speed: NoiseProcess
    source: str
    window_frames: int = DEFAULT_WINDOW_FRAMES
    order: int = DEFAULT_ORDER


@dataclass(frozen=True)
class ChannelMoments:
    """Autocovariances of one column's fit residuals at lags 0, 1, 2 frames (unit^2)."""

    acov: tuple[float, float, float]

    @property
    def sd(self) -> float:
        """Residual standard deviation."""
        return math.sqrt(max(self.acov[0], 0.0))

    @property
    def lag1(self) -> float:
        """Lag-1 (0.1 s) autocorrelation."""
        return self.acov[1] / self.acov[0] if self.acov[0] > 0 else math.nan

    @property
    def lag2(self) -> float:
        """Lag-2 (0.2 s) autocorrelation."""
        return self.acov[2] / self.acov[0] if self.acov[0] > 0 else math.nan


@dataclass(frozen=True)
class ResidualMoments:
    """Moments of the Savitzky-Golay residuals of a frame table's interior frames."""

    position: ChannelMoments
    speed: ChannelMoments
    n_frames: int
    n_segments: int
    window_frames: int
    order: int


@dataclass(frozen=True)
class NoiseEstimate:
    """Result of :func:`estimate_noise`.

    ``residuals`` are the observed moments, ``motion`` the subtracted moments of
    clean motion (or ``None``), ``predicted_lag2`` the lag-2 residual autocorrelation
    (position, speed) the fitted model implies, against ``residuals``' own lag 2
    (minus motion) as a check of the noise family.
    """

    model: MeasurementModel
    residuals: ResidualMoments
    motion: ResidualMoments | None
    predicted_lag2: tuple[float, float]

    @property
    def n_frames(self) -> int:
        """Interior frames used."""
        return self.residuals.n_frames


NGSIM = MeasurementModel(
    position=NoiseProcess(sd=0.06596, corr_s=0.2330),
    speed=NoiseProcess(sd=0.3356, corr_s=0.2577),
    source=(
        "NGSIM US-101, tests/data/ngsim/us101_commonroad_scenes.txt.gz (681 tracks, 46,233 "
        "rows) + us101_i80_carfollowing_slice.csv.gz location us-101 (2 tracks, 1,070 rows): "
        "34,408 interior frames (598 segments) of a quartic Savitzky-Golay fit over 21 "
        "frames; residual position sd 0.0273 m, lag-1/2 autocorrelation 0.682/0.007; speed "
        "sd 0.1200 m/s, 0.703/0.023. Reproduce: python -m trafficval.measurement tests/data/ngsim"
    ),
)
"""Measurement noise of NGSIM US-101 (see the module docstring and ``source``).

Per slice (same fit): the 18 CommonRoad scenes alone (33,378 interior frames)
give position 0.0663 m / 0.233 s, speed 0.338 m/s / 0.258 s (residual sd 0.0275 m,
0.1206 m/s); the two raw US-101 tracks (1,070 interior frames) 0.0586 m / 0.264 s,
0.255 m/s / 0.244 s (residual sd 0.0202 m, 0.0992 m/s); for comparison the seven
I-80 tracks (2,996) 0.044 m / 0.126 s, 0.266 m/s / 0.108 s, with a worse lag-2 fit
(model -0.34 against -0.13 observed, position), i.e. less smooth noise. No motion is subtracted:
real motion that the quartic cannot follow is counted as noise, so the sds are upper
bounds in that sense.
"""


# ----------------------------------------------------------------------------- helpers


def _gaussian_kernel(corr_frames: float) -> np.ndarray:
    """Unit-energy (sum of squares 1) Gaussian kernel giving autocorrelation sd ``corr_frames``."""
    s = corr_frames / math.sqrt(2.0)
    if s < 1e-6:
        return np.ones(1)
    half = max(1, math.ceil(KERNEL_HALF_WIDTH_SD * s))
    i = np.arange(-half, half + 1, dtype=float)
    g = np.exp(-0.5 * (i / s) ** 2)
    return g / math.sqrt(float(np.sum(g * g)))


def _process_acov(corr_frames: float, max_lag: int) -> np.ndarray:
    """Autocovariance (unit variance) of the generated process at lags 0..max_lag."""
    g = _gaussian_kernel(corr_frames)
    full = np.correlate(g, g, mode="full")[g.size - 1 :]
    out = np.zeros(max_lag + 1)
    n = min(max_lag + 1, full.size)
    out[:n] = full[:n]
    return out


def _residual_filter(window_frames: int, order: int) -> np.ndarray:
    """Coefficients f of residual_t = sum_j f_j x_{t+j}, j = -m..m (I - H at the centre)."""
    f = -savgol_coeffs(window_frames, order)
    f[window_frames // 2] += 1.0
    return f


def _residual_acov(
    process_acov: np.ndarray, window_frames: int, order: int, lags: int = 2
) -> np.ndarray:
    """Residual autocovariance at lags 0..``lags`` of a stationary process, in closed form.

    cov(r_t, r_{t+k}) = sum_d A(d) c(|k - d|), A the autocorrelation of the filter.
    """
    f = _residual_filter(window_frames, order)
    a = np.correlate(f, f, mode="full")
    d = np.arange(-(window_frames - 1), window_frames)
    c = np.zeros(window_frames + lags + 1)
    n = min(c.size, process_acov.size)
    c[:n] = process_acov[:n]
    return np.array([float(np.sum(a * c[np.abs(k - d)])) for k in range(lags + 1)])


def _model_residual_acov(corr_frames: float, window_frames: int, order: int) -> np.ndarray:
    return _residual_acov(
        _process_acov(corr_frames, window_frames + 3), window_frames, order, lags=2
    )


def _check_window(window_frames: int, order: int) -> None:
    if isinstance(window_frames, bool) or not isinstance(window_frames, (int, np.integer)):
        raise ValueError(f"window_frames must be an integer, got {window_frames!r}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"order must be an integer, got {order!r}")
    if window_frames < 5 or window_frames % 2 == 0:
        raise ValueError(f"window_frames must be odd and >= 5, got {window_frames}")
    if not 0 <= order <= window_frames - 3:
        raise ValueError(
            f"order must be in 0..window_frames - 3 = {window_frames - 3} (a higher order "
            f"interpolates the window), got {order}"
        )


def _check_table(frames: pd.DataFrame, columns: Sequence[str]) -> None:
    if not isinstance(frames, pd.DataFrame):
        raise ValueError(f"expected a pandas DataFrame frame table, got {type(frames).__name__}")
    need = (*TRACK_COLUMNS, "frame", *columns)
    missing = [c for c in need if c not in frames.columns]
    if missing:
        raise ValueError(f"frame table lacks column(s) {', '.join(missing)} (needs {need})")
    for c in ("frame", *columns):
        values = frames[c].to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"column {c} has {int(bad.sum())} NaN/inf value(s), first at row {i} "
                f"(vehicle {frames['vehicle_id'].iat[i]}, frame {frames['frame'].iat[i]})"
            )
    for c in TRACK_COLUMNS:
        if frames[c].isna().any():
            raise ValueError(f"column {c} has missing values")


def _segments(frames: pd.DataFrame) -> np.ndarray:
    """Segment id per row: a new segment at every new track and at every frame gap.

    Raises ValueError unless rows are grouped by track and frames increase within one.
    """
    n = len(frames)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    track = frames.groupby(list(TRACK_COLUMNS), sort=False, observed=True).ngroup().to_numpy()
    frame = frames["frame"].to_numpy(dtype=np.int64)
    new_track = np.r_[True, track[1:] != track[:-1]]
    if int(new_track.sum()) != int(track.max()) + 1:
        raise ValueError(
            "frame table rows are not grouped by track (location, period, vehicle_id): "
            "sort by location, period, vehicle_id, frame"
        )
    step = np.diff(frame)
    bad = ~new_track[1:] & (step <= 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0]) + 1
        raise ValueError(
            f"frames do not increase within a track (vehicle {frames['vehicle_id'].iat[i]}, "
            f"frame {frame[i - 1]} then {frame[i]}): sort by location, period, vehicle_id, frame"
        )
    new = new_track | np.r_[False, step != 1]
    return np.cumsum(new) - 1


def _position_in_segment(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index within its segment, length of its segment) per row."""
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    lengths = np.diff(np.r_[starts, seg.size])
    start_of_row = np.repeat(starts, lengths)
    return np.arange(seg.size) - start_of_row, np.repeat(lengths, lengths)


def residual_moments(
    frames: pd.DataFrame,
    *,
    window_frames: int = DEFAULT_WINDOW_FRAMES,
    order: int = DEFAULT_ORDER,
) -> ResidualMoments:
    """Moments of Savitzky-Golay residuals of ``y_m`` and ``v_mps`` on interior frames.

    Interior: the whole window lies in the frame's segment (consecutive frames of one
    track). Autocovariances are pooled over all interior pairs, about zero (the
    residual of a fit has mean zero). Applied to clean tracks this is the
    clean-motion bias that :func:`estimate_noise` can subtract.

    Raises
    ------
    ValueError
        Missing columns, NaN/inf, unsorted rows, a bad window, or fewer than
        ``MIN_INTERIOR_FRAMES`` interior frames.
    """
    _check_window(window_frames, order)
    _check_table(frames, NOISED_COLUMNS)
    seg = _segments(frames)
    idx, length = _position_in_segment(seg)
    m = window_frames // 2
    interior = (idx >= m) & (idx < length - m)
    n_int = int(interior.sum())
    if n_int < MIN_INTERIOR_FRAMES:
        raise ValueError(
            f"too few usable frames: {n_int} interior frames (a {window_frames}-frame window "
            f"inside a run of consecutive frames), need >= {MIN_INTERIOR_FRAMES}"
        )
    h = savgol_coeffs(window_frames, order)
    seg_int = seg[interior]
    rows = np.flatnonzero(interior)
    moments = []
    for col in NOISED_COLUMNS:
        x = frames[col].to_numpy(dtype=float)
        # residual of the fit centred on each row; only interior rows are used, whose
        # window does not reach into a neighbouring segment
        r = (x - correlate1d(x, h, mode="nearest"))[interior]
        acov = []
        for lag in range(3):
            same = (seg_int[lag:] == seg_int[: n_int - lag]) & (
                rows[lag:] - rows[: n_int - lag] == lag
            )
            prod = r[lag:] * r[: r.size - lag]
            acov.append(float(np.mean(prod[same])))
        moments.append(ChannelMoments((acov[0], acov[1], acov[2])))
    return ResidualMoments(
        position=moments[0],
        speed=moments[1],
        n_frames=n_int,
        n_segments=int(np.unique(seg_int).size),
        window_frames=int(window_frames),
        order=int(order),
    )


def _fit_channel(
    acov: np.ndarray, window_frames: int, order: int, name: str
) -> tuple[NoiseProcess, float]:
    """(sd, corr) matching residual variance and lag-1 autocorrelation; and the implied lag 2."""
    if not acov[0] > 0:
        raise ValueError(
            f"{name}: no residual variance left ({acov[0]:.3g}) after subtracting the motion: "
            "nothing to estimate"
        )
    target = acov[1] / acov[0]
    hi = max(1.0, _MAX_CORR_FRAMES_PER_WINDOW * window_frames)
    grid = np.linspace(0.0, hi, 121)

    def lag1(corr_frames: float) -> float:
        c = _model_residual_acov(corr_frames, window_frames, order)
        return float(c[1] / c[0])

    r1 = np.array([lag1(e) for e in grid])
    falling = np.flatnonzero(np.diff(r1) < -1e-12)
    top = int(falling[0]) if falling.size else grid.size - 1
    if not r1[0] <= target <= r1[top]:
        raise ValueError(
            f"{name}: residual lag-1 autocorrelation {target:.3f} is outside what the "
            f"Gaussian-correlated noise family gives with a {window_frames}-frame order-{order} "
            f"fit ({r1[0]:.3f} for white noise .. {r1[top]:.3f} at corr_s "
            f"{grid[top] * FRAME_S:.2f} s); try another window"
        )
    if target == r1[0]:
        corr = 0.0
    else:
        j = int(np.searchsorted(r1[: top + 1], target))
        corr = float(brentq(lambda e: lag1(e) - target, grid[j - 1], grid[j], xtol=1e-10))
    c = _model_residual_acov(corr, window_frames, order)
    sd = math.sqrt(acov[0] / c[0])
    return NoiseProcess(sd=sd, corr_s=corr * FRAME_S), float(c[2] / c[0])


def estimate_noise(
    frames: pd.DataFrame,
    *,
    window_frames: int = DEFAULT_WINDOW_FRAMES,
    order: int = DEFAULT_ORDER,
    motion: ResidualMoments | None = None,
    source: str = "estimate_noise",
) -> NoiseEstimate:
    """Estimate the measurement model of a frame table from its fit residuals.

    For each of ``y_m`` and ``v_mps`` the residual variance and lag-1
    autocorrelation of a Savitzky-Golay fit (``window_frames``, ``order``) on
    interior frames are matched to the closed-form moments of Gaussian-correlated
    noise through the same fit, giving sd and corr_s.

    Parameters
    ----------
    frames : DataFrame
        Frame table (``location, period, vehicle_id, frame, y_m, v_mps``), sorted by
        track and frame; frame gaps start new segments.
    window_frames, order : int
        The fit; odd window >= 5, order <= window - 3.
    motion : ResidualMoments, optional
        Residual moments of the noise-free motion (:func:`residual_moments` of the
        clean tracks, or of statistically equivalent ones), same fit. Motion and
        noise are independent, so their residual autocovariances add; these are
        subtracted before matching (the clean-motion bias).
    source : str
        Recorded in the model.

    Raises
    ------
    ValueError
        Invalid table or fit (see :func:`residual_moments`), ``motion`` of another
        fit, no variance left after subtracting ``motion``, or residuals outside the
        noise family (lag-1 autocorrelation beyond its range).
    """
    res = residual_moments(frames, window_frames=window_frames, order=order)
    if motion is not None and (motion.window_frames, motion.order) != (window_frames, order):
        raise ValueError(
            f"motion moments are of a {motion.window_frames}-frame order-{motion.order} fit, "
            f"the estimate uses {window_frames}/{order}"
        )
    processes = []
    lag2 = []
    for name in ("position", "speed"):
        acov = np.array(getattr(res, name).acov)
        if motion is not None:
            acov = acov - np.array(getattr(motion, name).acov)
        proc, l2 = _fit_channel(acov, window_frames, order, name)
        processes.append(proc)
        lag2.append(l2)
    model = MeasurementModel(
        position=processes[0],
        speed=processes[1],
        source=source,
        window_frames=int(window_frames),
        order=int(order),
    )
    return NoiseEstimate(
        model=model, residuals=res, motion=motion, predicted_lag2=(lag2[0], lag2[1])
    )


def _segment_noise(seg: np.ndarray, process: NoiseProcess, rng: np.random.Generator) -> np.ndarray:
    """Noise per row, independent between segments, stationary within one.

    Rows are laid out on one line with ``2 * half`` fresh white-noise samples between
    segments (and ``half`` at either end), so the filtered values of two segments
    share no white-noise sample: no correlation across a boundary, no edge effect.
    """
    g = _gaussian_kernel(process.corr_s / FRAME_S)
    half = g.size // 2
    pos = np.arange(seg.size) + seg * (2 * half) + half
    white = rng.standard_normal(int(pos[-1]) + half + 1)
    filtered = convolve1d(white, g, mode="constant")
    return process.sd * filtered[pos]


def apply_noise(
    frames: pd.DataFrame, model: MeasurementModel, rng: np.random.Generator
) -> pd.DataFrame:
    """A copy of ``frames`` with the measurement noise of ``model`` added.

    ``y_m`` and ``v_mps`` get independent noise, independent between segments
    (tracks, and runs of consecutive frames within a track). Speeds are clipped at
    0 (a vehicle at rest is measured at rest or moving, never backwards; this biases
    the mean of near-zero speeds up by at most ~0.4 sd). ``a_mps2`` gets the time
    derivative of the change made to the speed (centred differences within a
    segment, one-sided at its ends), so a table whose acceleration was the derivative
    of its speed keeps that relation. Other columns (``space_headway_m``, ``x_m``) are
    left as they are. A model with both sds 0 returns an unchanged copy; the random
    numbers drawn depend only on the table's segment layout, the model and ``rng``.

    Raises
    ------
    ValueError
        Missing columns, NaN/inf in them, or rows not sorted by track and frame.
    """
    if not isinstance(model, MeasurementModel):
        raise ValueError(f"model must be a MeasurementModel, got {type(model).__name__}")
    _check_table(frames, NOISED_COLUMNS)
    out = frames.copy()
    if len(frames) == 0 or (model.position.sd == 0 and model.speed.sd == 0):
        return out
    seg = _segments(frames)
    if model.position.sd > 0:
        y = frames["y_m"].to_numpy(dtype=float)
        out["y_m"] = y + _segment_noise(seg, model.position, rng)
    if model.speed.sd > 0:
        v = frames["v_mps"].to_numpy(dtype=float)
        v_new = np.maximum(v + _segment_noise(seg, model.speed, rng), 0.0)
        out["v_mps"] = v_new
        if "a_mps2" in frames.columns:
            dv = v_new - v
            same_next = np.r_[seg[1:] == seg[:-1], False]
            same_prev = np.r_[False, seg[1:] == seg[:-1]]
            nxt = np.r_[dv[1:], 0.0]
            prv = np.r_[0.0, dv[:-1]]
            grad = np.where(
                same_next & same_prev,
                (nxt - prv) / 2.0,
                np.where(same_next, nxt - dv, np.where(same_prev, dv - prv, 0.0)),
            )
            out["a_mps2"] = frames["a_mps2"].to_numpy(dtype=float) + grad / FRAME_S
    return out


def _us101_slices(data_dir: Path) -> pd.DataFrame:
    from trafficval.ingest import combine, read_source

    scenes, _ = read_source(data_dir / "us101_commonroad_scenes.txt.gz")
    raw, _ = read_source(data_dir / "us101_i80_carfollowing_slice.csv.gz", location="us-101")
    return combine([scenes, raw], ["us101_commonroad_scenes", "us101_i80_carfollowing_slice"])


def main(argv: Sequence[str] | None = None) -> None:
    """Print the estimate on the bundled US-101 slices (reproduces :data:`NGSIM`)."""
    parser = argparse.ArgumentParser(prog="python -m trafficval.measurement")
    parser.add_argument("data_dir", type=Path, help="directory of the NGSIM slices")
    parser.add_argument("--window-frames", type=int, default=DEFAULT_WINDOW_FRAMES)
    parser.add_argument("--order", type=int, default=DEFAULT_ORDER)
    args = parser.parse_args(argv)
    est = estimate_noise(
        _us101_slices(args.data_dir), window_frames=args.window_frames, order=args.order
    )
    r = est.residuals
    print(f"interior frames {r.n_frames}, segments {r.n_segments}")
    for name in ("position", "speed"):
        ch, proc = getattr(r, name), getattr(est.model, name)
        i = 0 if name == "position" else 1
        print(
            f"{name}: residual sd {ch.sd:.4f} lag1 {ch.lag1:.3f} lag2 {ch.lag2:.3f} "
            f"(model lag2 {est.predicted_lag2[i]:.3f}) -> sd {proc.sd:.4f} corr_s {proc.corr_s:.4f}"
        )


if __name__ == "__main__":
    main()
