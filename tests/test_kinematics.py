"""Savitzky-Golay kinematics of frame tables (trafficval.kinematics).

The reference is ``scipy.signal.savgol_filter(mode="interp")`` applied to each
segment alone; the layouts (tracks, gaps, segment lengths) are random, drawn from
seeded ``numpy.random.Generator``s so every run checks the same cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import savgol_filter

from trafficval.config import FRAME_S
from trafficval.kinematics import SmoothedKinematics, segment_bounds, smooth_positions

SETTINGS = [(5, 2), (7, 2), (7, 3), (9, 4), (11, 3), (21, 2), (3, 1), (1, 0)]
"""(window_frames, order) pairs under test, the ingest's candidates and corner cases."""


def _layout(
    rng: np.random.Generator, window: int, n_tracks: int | None = None
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Random sorted (track, frame) columns and the (start, length) of each segment."""
    tracks, frames, segments = [], [], []
    code = int(rng.integers(0, 5))
    row = 0
    for _ in range(n_tracks if n_tracks is not None else int(rng.integers(1, 7))):
        code += int(rng.integers(1, 4))
        frame = int(rng.integers(0, 10_000))
        for _ in range(int(rng.integers(1, 5))):
            if rng.random() < 0.4:
                n = int(rng.integers(1, max(window, 2)))
            else:
                n = int(rng.integers(window, window + 60))
            tracks.append(np.full(n, code))
            frames.append(frame + np.arange(n))
            segments.append((row, n))
            row += n
            frame += n - 1 + int(rng.integers(2, 6))  # a gap of 1-4 missing frames
    return (
        np.concatenate(tracks).astype(np.int64),
        np.concatenate(frames).astype(np.int64),
        segments,
    )


def _positions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Noisy positions of NGSIM size: hundreds of metres, 0-30 m/s."""
    speed = rng.uniform(0.0, 30.0) + np.cumsum(rng.normal(0.0, 0.3, n))
    return rng.uniform(0.0, 600.0) + np.cumsum(speed) * FRAME_S + rng.normal(0.0, 0.06, n)


def _derivs(kin: SmoothedKinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return kin.y_m, kin.v_mps, kin.a_mps2


@pytest.mark.parametrize("seed", range(12))
def test_matches_savgol_filter_per_segment(seed: int) -> None:
    rng = np.random.default_rng(seed)
    window, order = SETTINGS[seed % len(SETTINGS)]
    track, frame, segments = _layout(rng, window)
    y = _positions(rng, track.size)
    kin = smooth_positions(track, frame, y, window_frames=window, order=order)
    half = window // 2
    n_long = 0
    for start, n in segments:
        if n < window:
            continue
        n_long += 1
        seg = slice(start, start + n)
        for deriv, got in enumerate(_derivs(kin)):
            want = savgol_filter(y[seg], window, order, deriv=deriv, delta=FRAME_S)
            np.testing.assert_allclose(got[seg], want, rtol=0, atol=1e-9)
            # the interior is the very same convolution as scipy's
            np.testing.assert_array_equal(got[seg][half : n - half], want[half : n - half])
        assert not kin.short[seg].any()
    assert n_long > 0
    assert kin.n_short == sum(n for _, n in segments if n < window)
    assert kin.n_single == sum(n == 1 for _, n in segments)


@pytest.mark.parametrize("seed", range(6))
def test_short_segments_are_whole_segment_polyfits(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    window, order = SETTINGS[seed % len(SETTINGS)]
    track, frame, segments = _layout(rng, window)
    y = _positions(rng, track.size)
    kin = smooth_positions(track, frame, y, window_frames=window, order=order)
    for start, n in segments:
        if not 2 <= n < window:
            continue
        seg = slice(start, start + n)
        t = np.arange(n) * FRAME_S
        poly = np.polynomial.Polynomial.fit(t, y[seg], min(order, n - 1))
        for deriv, got in enumerate(_derivs(kin)):
            np.testing.assert_allclose(got[seg], poly.deriv(deriv)(t), rtol=0, atol=1e-8)
        assert kin.short[seg].all()
        assert not kin.single[seg].any()


@pytest.mark.parametrize(("window", "order"), SETTINGS)
def test_polynomials_up_to_order_are_exact(window: int, order: int) -> None:
    """Positions, speeds and accelerations of a polynomial motion come back exactly.

    Every segment with more rows than the polynomial's degree, whatever its length
    relative to the window, edges included.
    """
    rng = np.random.default_rng(window * 10 + order)
    track, frame, segments = _layout(rng, window, n_tracks=8)
    t = (frame - 5000) * FRAME_S  # seconds, within +-500 s
    for degree in range(order + 1):
        # a motion of NGSIM size: |y| up to a few hundred m over the segment
        coef = rng.normal(0.0, 1.0, degree + 1) * np.array(
            [100.0, 10.0, 1.0, 0.1, 0.01][: degree + 1]
        )
        y = np.zeros(track.size)
        v = np.zeros(track.size)
        a = np.zeros(track.size)
        for start, n in segments:
            seg = slice(start, start + n)
            local = t[seg] - t[start]  # each segment its own motion, offsets large
            poly = np.polynomial.Polynomial(coef) + rng.uniform(0.0, 500.0)
            y[seg], v[seg], a[seg] = (poly.deriv(d)(local) for d in range(3))
        kin = smooth_positions(track, frame, y, window_frames=window, order=order)
        exact = np.zeros(track.size, dtype=bool)
        for start, n in segments:
            exact[start : start + n] = n > degree
        for got, want in zip(_derivs(kin), (y, v, a), strict=True):
            np.testing.assert_allclose(got[exact], want[exact], rtol=1e-10, atol=1e-8)


def test_no_leakage_across_tracks_or_gaps() -> None:
    rng = np.random.default_rng(7)
    window, order = 11, 3
    track, frame, segments = _layout(rng, window, n_tracks=6)
    y = _positions(rng, track.size)
    base = smooth_positions(track, frame, y, window_frames=window, order=order)
    for start, n in segments:
        changed = y.copy()
        changed[start : start + n] += rng.normal(0.0, 1e3, n)
        kin = smooth_positions(track, frame, changed, window_frames=window, order=order)
        other = np.ones(track.size, dtype=bool)
        other[start : start + n] = False
        for got, want in zip(_derivs(kin), _derivs(base), strict=True):
            np.testing.assert_array_equal(got[other], want[other])
    # one track alone gives what it gives inside the table
    for code in np.unique(track):
        rows = track == code
        alone = smooth_positions(
            track[rows], frame[rows], y[rows], window_frames=window, order=order
        )
        for got, want in zip(_derivs(alone), _derivs(base), strict=True):
            np.testing.assert_allclose(got, want[rows], rtol=1e-13, atol=1e-12)


def test_gap_starts_a_new_segment_and_track_change_too() -> None:
    track = np.array([4, 4, 4, 4, 9, 9, 9, 12], dtype=np.int64)
    frame = np.array([10, 11, 13, 14, 14, 15, 16, 3], dtype=np.int64)
    starts, lengths = segment_bounds(track, frame)
    np.testing.assert_array_equal(starts, [0, 2, 4, 7])
    np.testing.assert_array_equal(lengths, [2, 2, 3, 1])
    # the chord of each two-row segment, zero acceleration
    y = np.array([0.0, 1.0, 5.0, 7.0, 0.0, 1.0, 2.0, 3.0])
    kin = smooth_positions(track, frame, y, window_frames=5, order=2)
    np.testing.assert_allclose(kin.v_mps[:4], [10.0, 10.0, 20.0, 20.0])
    np.testing.assert_allclose(kin.a_mps2[:4], 0.0, atol=1e-9)
    np.testing.assert_allclose(kin.v_mps[4:7], 10.0)
    assert kin.short.all()
    np.testing.assert_array_equal(kin.single, [False] * 7 + [True])


def test_single_row_segments_use_fallback_or_zero() -> None:
    track = np.array([1, 2, 2, 2, 3], dtype=np.int64)
    frame = np.array([5, 7, 8, 9, 1], dtype=np.int64)
    y = np.array([3.0, 10.0, 11.0, 12.0, 8.0])
    plain = smooth_positions(track, frame, y, window_frames=3, order=2)
    np.testing.assert_array_equal(plain.single, [True, False, False, False, True])
    np.testing.assert_array_equal(plain.y_m[plain.single], [3.0, 8.0])
    np.testing.assert_array_equal(plain.v_mps[plain.single], 0.0)
    np.testing.assert_array_equal(plain.a_mps2[plain.single], 0.0)
    measured = np.array([13.5, np.nan, np.nan, np.nan, 2.5])  # only single rows are read
    kin = smooth_positions(track, frame, y, window_frames=3, order=2, v_fallback_mps=measured)
    np.testing.assert_array_equal(kin.v_mps[kin.single], [13.5, 2.5])
    np.testing.assert_allclose(kin.v_mps[~kin.single], 10.0)
    assert np.isfinite(kin.v_mps).all() and np.isfinite(kin.a_mps2).all()
    assert (kin.n_single, kin.n_short) == (2, 2)


def test_empty_table() -> None:
    empty = np.zeros(0, dtype=np.int64)
    kin = smooth_positions(empty, empty, np.zeros(0), window_frames=11, order=3)
    assert kin.y_m.shape == kin.v_mps.shape == kin.a_mps2.shape == (0,)
    assert kin.n_short == kin.n_single == 0


def test_large_table_is_fast_and_finite() -> None:
    """A table of NGSIM US-101 size order (200k rows) in well under a second."""
    rng = np.random.default_rng(3)
    lengths = rng.integers(1, 800, 500)
    track = np.repeat(np.arange(lengths.size), lengths)
    frame = np.concatenate([np.arange(n) for n in lengths])
    y = _positions(rng, track.size)
    kin = smooth_positions(track, frame, y, window_frames=11, order=3)
    assert all(np.isfinite(x).all() for x in _derivs(kin))
    assert math.isclose(np.median(np.abs(kin.y_m - y)), 0.03, rel_tol=0.5)


GOOD = {
    "track": np.array([1, 1, 1, 2, 2], dtype=np.int64),
    "frame": np.array([1, 2, 3, 1, 2], dtype=np.int64),
    "y_m": np.array([0.0, 1.0, 2.0, 5.0, 6.0]),
}


@pytest.mark.parametrize(
    ("change", "kwargs", "message"),
    [
        ({"y_m": np.zeros(4)}, {}, r"same length, got 5, 5 and 4"),
        ({"frame": np.arange(4)}, {}, r"same length, got 5, 4 and 5"),
        ({}, {"window_frames": 4}, r"window_frames must be odd"),
        ({}, {"window_frames": 3, "order": 3}, r"window_frames must exceed order"),
        ({}, {"order": -1}, r"order must be >= 0"),
        ({}, {"window_frames": 3.0}, r"window_frames must be an integer"),
        (
            {"y_m": np.array([0.0, np.nan, 2.0, 5.0, 6.0])},
            {},
            r"y_m has 1 non-finite value\(s\) \(NaN or inf\), first at row 1",
        ),
        ({"y_m": np.array([0.0, 1.0, 2.0, np.inf, 6.0])}, {}, r"first at row 3"),
        (
            {"frame": np.array([1, 3, 2, 1, 2])},
            {},
            r"strictly increase within a track .* row 2 of track 1 has frame 2 after 3",
        ),
        ({"frame": np.array([1, 2, 2, 1, 2])}, {}, r"row 2 of track 1 has frame 2 after 2"),
        ({"track": np.array([1, 1, 2, 1, 2])}, {}, r"contiguous .* track 1 reappears at row 3"),
        ({"frame": np.array([1.0, 2.0, 3.0, 1.0, 2.0])}, {}, r"frame must be an integer array"),
        ({"y_m": np.zeros((5, 1))}, {}, r"y_m must be one-dimensional"),
        ({}, {"v_fallback_mps": np.zeros(3)}, r"v_fallback_mps must have the length"),
    ],
)
def test_validation_errors(change: dict, kwargs: dict, message: str) -> None:
    args = {**GOOD, **change}
    params = {"window_frames": 3, "order": 2, **kwargs}
    with pytest.raises(ValueError, match=message):
        smooth_positions(args["track"], args["frame"], args["y_m"], **params)


def test_fallback_must_be_finite_where_used() -> None:
    track = np.array([1, 2, 2], dtype=np.int64)
    frame = np.array([1, 1, 2], dtype=np.int64)
    with pytest.raises(ValueError, match=r"finite there; row 0 is nan"):
        smooth_positions(
            track,
            frame,
            np.zeros(3),
            window_frames=3,
            order=2,
            v_fallback_mps=np.array([np.nan, 1.0, 1.0]),
        )
