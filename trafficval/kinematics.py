"""Position-consistent smoothed kinematics of trajectory tracks (Savitzky-Golay).

Why
---
NGSIM speeds are noisy (sd about 0.22 m/s per 0.1 s frame, strongly
autocorrelated) and so are positions (sd about 0.06 m). A decision step's action
is classified from the mean acceleration over the step, ``(v_end - v_start) / 1 s``,
against the thresholds 0.25 and 3.0 m/s^2; from raw speeds that difference has
an error sd of about 0.31 m/s^2 (unless the speed noise is correlated over ~1 s),
more than the 0.25 m/s^2 maintain threshold. Here speeds and accelerations are instead the first and
second derivatives of a local least-squares polynomial fitted to the *positions*
(a Savitzky-Golay filter, [1]_, [2]_), so smoothed positions, speeds and
accelerations belong to one and the same motion.

What
----
A frame table (rows sorted by track and frame) is cut into *segments*: runs of
consecutive frames (frame difference 1) of one track. Nothing is ever fitted
across a track boundary or a gap. Per segment of ``n`` rows:

* ``n >= window_frames``: exactly ``scipy.signal.savgol_filter(y, window_frames,
  order, deriv=d, delta=FRAME_S, mode="interp")``: rows at least half a window
  from both segment ends get the centred filter (one ``convolve1d`` of the whole
  concatenated column, bit-for-bit what ``savgol_filter`` computes), and the
  ``window_frames // 2`` rows at each end get the polynomial fitted to the first
  (last) ``window_frames`` rows of the segment evaluated at their own position
  (``savgol_coeffs(..., pos=p)``; equal to scipy's ``polyfit``/``polyval`` edge
  fit to rounding: about 1e-10 m, m/s, m/s^2 or better at positions of hundreds
  of metres).
* ``2 <= n < window_frames`` (*short*): the least-squares polynomial of degree
  ``min(order, n - 1)`` through the whole segment, evaluated at every row (a
  two-row segment gets the chord speed and zero acceleration).
* ``n == 1`` (*single*): the position is kept, the acceleration is 0, and the speed
  is ``v_fallback_mps`` at that row if given (e.g. the measured speed), else 0;
  such rows are flagged in :attr:`SmoothedKinematics.single` so callers can drop
  or mark them. No output is ever NaN.

A polynomial track of degree ``<= order`` is reproduced exactly (to rounding) at
every row of every segment with more than ``degree`` rows, edges included.
Everything is vectorised: the edge fits are one matrix product per derivative for
all segments and offsets at once, and the only other loop runs over the distinct
short-segment lengths (fewer than ``window_frames``), never over tracks or rows.

Measured choice of window and order
-----------------------------------
Simulated clean tracks with piecewise-constant acceleration per 1 s step (maintain
N(0, 0.075), accelerate U[0.5, 2.5], decelerate U[-2.5, -0.5], hard
+-(3.5 + |N(0, 0.3)|) m/s^2 with probabilities 0.4/0.2/0.2/0.1/0.1; speed starts at
12 m/s and each step's acceleration is clipped so the speed stays in
2.8..24.4 m/s; positions integrated exactly): 4000 tracks of 40 steps (160 000
steps, standard error of an agreement about 0.1 %). Position noise sd 0.06 m:
white, or white noise smoothed by a Gaussian kernel of sd 0.1/0.2/0.3 s and
rescaled to sd 0.06 m. Each step is classified (maintain |a| < 0.25,
(de)accelerate 0.25 <= |a| < 3, hard |a| >= 3 m/s^2, with sign: five classes) from
``a = (v_s(end) - v_s(start)) / 1 s`` and compared with the class of the true step
acceleration. Agreement in % over all steps (first and last step included; the
interior steps alone differ by < 1 point):

===== ===== ===== ===== ===== ===== ===== ===== ===== =====
order noise  W=5   W=7   W=9  W=11  W=13  W=15  W=17  W=21
===== ===== ===== ===== ===== ===== ===== ===== ===== =====
2     white  78.2  82.5  79.3  73.5  68.3  63.7  59.9  53.7
2     0.1 s  74.4  77.8  76.0  71.4  66.9  63.0  59.5  53.6
2     0.2 s  80.3  78.6  75.1  70.7  66.3  62.6  59.3  53.6
2     0.3 s  83.9  80.4  75.8  70.9  66.4  62.5  59.1  53.4
2     none   97.0  90.6  82.0  74.9  69.0  63.9  60.0  53.6
3     white  55.2  69.4  78.3  83.5  87.9  87.5  85.6  81.1
3     0.1 s  64.8  68.7  73.3  77.7  80.8  81.2  80.3  77.6
3     0.2 s  79.9  79.8  80.1  80.3  80.1  79.6  78.6  76.2
3     0.3 s  86.1  85.5  84.6  83.6  82.5  81.1  79.6  76.5
3     none   99.8  99.5  98.8  97.6  95.8  93.3  90.1  83.2
===== ===== ===== ===== ===== ===== ===== ===== ===== =====

Baseline, raw speeds with noise sd 0.22 m/s (white, or Gaussian kernel of sd
0.1/0.2/0.3/0.5/1.0 s): 79.7/79.6/79.6/80.4/84.9/94.3 %. Order 2 is much worse than
order 3 because its speed is the slope of the fit, which the kink of the speed at
a step boundary biases (see the noise-free rows); order 3 has the speed filter of
order 4.

Speed error sd (smoothed minus true speed, all frames, m/s):

===== ===== ===== ===== ===== ===== ===== ===== ===== =====
order noise  W=5   W=7   W=9  W=11  W=13  W=15  W=17  W=21
===== ===== ===== ===== ===== ===== ===== ===== ===== =====
2     white 0.200 0.133 0.119 0.130 0.154 0.186 0.223 0.304
2     0.2 s 0.180 0.161 0.151 0.155 0.171 0.197 0.230 0.308
3     white 0.578 0.314 0.210 0.157 0.127 0.112 0.106 0.107
3     0.1 s 0.393 0.324 0.261 0.214 0.180 0.158 0.144 0.132
3     0.2 s 0.212 0.206 0.197 0.184 0.171 0.160 0.152 0.142
3     0.3 s 0.142 0.142 0.141 0.140 0.139 0.138 0.138 0.138
3     none  0.015 0.022 0.030 0.038 0.048 0.060 0.072 0.091
===== ===== ===== ===== ===== ===== ===== ===== ===== =====

Recommended: ``window_frames=13, order=3`` (1.3 s), the best mean (82.8 %) and
best worst case (80.1 %) over the four noise models, 95.8 % on clean tracks,
speed error sd 0.13-0.18 m/s (a closing speed, the difference of two vehicles'
speeds, about sqrt(2) times that: above the 0.1 m/s ``stable_mps`` threshold).
Caveat: position noise with a 0.2 s kernel is the model that fits both quoted
NGSIM figures at once (its frame differences have sd 0.21 m/s, lag-1
autocorrelation 0.94), and under it every setting, and the raw speeds, agree
about 80 %: that noise lies in the band of the 1 s signal and no window removes
it. Whether smoothing beats the measured speeds on the real data depends on the
real noise correlation (raw speeds win if their noise is correlated over about
1 s), which should be measured on the data before the choice is final.

References
----------
.. [1] A. Savitzky and M. J. E. Golay, "Smoothing and differentiation of data by
   simplified least squares procedures", Analytical Chemistry 36(8), 1627-1639,
   1964.
.. [2] R. W. Schafer, "What is a Savitzky-Golay filter?", IEEE Signal Processing
   Magazine 28(4), 111-117, 2011.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from scipy.ndimage import convolve1d
from scipy.signal import savgol_coeffs

from trafficval.config import FRAME_S

__all__ = ["SmoothedKinematics", "segment_bounds", "smooth_positions"]

N_DERIVS = 3
"""Derivatives returned: position (0), speed (1), acceleration (2)."""


@dataclass(frozen=True, eq=False)
class SmoothedKinematics:
    """Smoothed positions, speeds and accelerations of a frame table's rows.

    Attributes
    ----------
    y_m, v_mps, a_mps2 : ndarray of float64, shape (n_rows,)
        Fitted position (m), its first (m/s) and second (m/s^2) time derivative.
    short : ndarray of bool, shape (n_rows,)
        Row lies in a segment shorter than the window (whole-segment fit of degree
        ``min(order, n - 1)``; less smoothing, fewer rows to average over).
    single : ndarray of bool, shape (n_rows,)
        Row is a one-row segment: its speed is the fallback (or 0), acceleration 0.
        ``single`` implies ``short``.
    """

    y_m: npt.NDArray[np.float64]
    v_mps: npt.NDArray[np.float64]
    a_mps2: npt.NDArray[np.float64]
    short: npt.NDArray[np.bool_]
    single: npt.NDArray[np.bool_]

    @property
    def n_short(self) -> int:
        """Rows in segments shorter than the window (one-row segments included)."""
        return int(np.count_nonzero(self.short))

    @property
    def n_single(self) -> int:
        """Rows that are a segment on their own (speed not fitted)."""
        return int(np.count_nonzero(self.single))


@lru_cache(maxsize=256)
def _fit_matrix(n: int, degree: int, deriv: int, delta_s: float) -> npt.NDArray[np.float64]:
    """Row ``p`` maps ``n`` samples to the fitted ``deriv``-th derivative at sample ``p``.

    Built from :func:`scipy.signal.savgol_coeffs` with ``pos=p`` (``use="dot"``):
    the least-squares polynomial of ``degree`` through the ``n`` samples, spaced
    ``delta_s`` apart, differentiated ``deriv`` times and evaluated at sample
    ``p``. Cached (a handful of ``(n, degree)`` pairs per call) and read-only.
    """
    rows = [
        savgol_coeffs(n, degree, deriv=deriv, delta=delta_s, pos=p, use="dot") for p in range(n)
    ]
    matrix = np.asarray(rows, dtype=np.float64).reshape(n, n)
    matrix.setflags(write=False)
    return matrix


def _fit(
    samples: npt.NDArray[np.float64], matrix: npt.NDArray[np.float64], deriv: int
) -> npt.NDArray[np.float64]:
    """``samples @ matrix.T`` (one window per row), relative to each window's first sample.

    The fit is linear and reproduces constants, so subtracting the first sample
    and adding it back to the positions changes nothing but rounding: the products
    are of metres within the window instead of hundreds of metres along the road,
    which keeps the edge speeds and accelerations as accurate as scipy's
    ``polyfit`` edge fit (about 1e-11 instead of 1e-9 for order 4).
    """
    reference = samples[:, :1]
    fitted = (samples - reference) @ matrix.T
    return fitted + reference if deriv == 0 else fitted


def _as_1d(name: str, values: npt.ArrayLike) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    return array


def _check_params(window_frames: int, order: int) -> None:
    for name, value in (("window_frames", window_frames), ("order", order)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    if window_frames % 2 == 0:
        raise ValueError(f"window_frames must be odd (a centred window), got {window_frames}")
    if window_frames <= order:
        raise ValueError(
            f"window_frames must exceed order, got window_frames={window_frames}, order={order}"
        )


def segment_bounds(
    track: npt.ArrayLike, frame: npt.ArrayLike
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Start row and length of each segment (run of consecutive frames of one track).

    Parameters
    ----------
    track : array_like of int, shape (n_rows,)
        Track code of each row; the rows of a track are contiguous.
    frame : array_like of int, shape (n_rows,)
        Frame number (10 Hz); strictly increasing within a track.

    Returns
    -------
    starts, lengths : ndarray of int64, shape (n_segments,)
        A new segment starts at each track's first row and after each gap
        (frame difference > 1), because a fit across a gap would invent motion
        for the missing frames.

    Raises
    ------
    ValueError
        If the arrays are not 1-D integer arrays of equal length, a track's rows
        are not contiguous, or frames do not strictly increase within a track.
    """
    track_a = _as_1d("track", track)
    frame_a = _as_1d("frame", frame)
    if track_a.shape != frame_a.shape:
        raise ValueError(
            f"track and frame must have the same length, got {track_a.size} and {frame_a.size}"
        )
    for name, array in (("track", track_a), ("frame", frame_a)):
        if array.size and not np.issubdtype(array.dtype, np.integer):
            raise ValueError(f"{name} must be an integer array, got dtype {array.dtype}")
    n_rows = track_a.size
    if n_rows == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy()
    track_a = track_a.astype(np.int64, copy=False)
    frame_a = frame_a.astype(np.int64, copy=False)
    new_track = track_a[1:] != track_a[:-1]
    n_tracks = int(np.unique(track_a).size)
    if int(np.count_nonzero(new_track)) + 1 != n_tracks:
        _, first = np.unique(track_a, return_index=True)
        later = np.flatnonzero(new_track) + 1
        back = later[np.isin(later, first, invert=True)]
        row = int(back[0])
        raise ValueError(
            f"the rows of a track must be contiguous (sort by track, frame): track "
            f"{int(track_a[row])} reappears at row {row}"
        )
    step = np.diff(frame_a)
    bad = np.flatnonzero(~new_track & (step <= 0))
    if bad.size:
        row = int(bad[0]) + 1
        raise ValueError(
            f"frame must strictly increase within a track (sort by track, frame): row "
            f"{row} of track {int(track_a[row])} has frame {int(frame_a[row])} after "
            f"{int(frame_a[row - 1])}"
        )
    starts = np.concatenate(([0], np.flatnonzero(new_track | (step != 1)) + 1))
    lengths = np.diff(np.append(starts, n_rows))
    return starts.astype(np.int64), lengths.astype(np.int64)


def smooth_positions(
    track: npt.ArrayLike,
    frame: npt.ArrayLike,
    y_m: npt.ArrayLike,
    *,
    window_frames: int,
    order: int,
    v_fallback_mps: npt.ArrayLike | None = None,
) -> SmoothedKinematics:
    """Savitzky-Golay positions, speeds and accelerations, per segment of each track.

    Parameters
    ----------
    track : array_like of int, shape (n_rows,)
        Track code of each row; rows sorted by track and frame, tracks contiguous.
    frame : array_like of int, shape (n_rows,)
        Frame number (period ``FRAME_S`` = 0.1 s), strictly increasing within a
        track; a difference > 1 is a gap, which starts a new segment.
    y_m : array_like of float, shape (n_rows,)
        Position along the road (m), finite.
    window_frames : int
        Frames per local fit; odd and greater than ``order``.
    order : int
        Degree of the local polynomial (>= 0; speeds need >= 1, accelerations >= 2).
    v_fallback_mps : array_like of float, shape (n_rows,), optional
        Speed reported for one-row segments, which have no fitted speed (e.g. the
        measured speed); only its values at such rows are used and they must be
        finite. Without it those rows get speed 0. Either way they are flagged.

    Returns
    -------
    SmoothedKinematics
        Arrays in the input's row order; see the module docstring for the fit of
        each kind of segment.

    Raises
    ------
    ValueError
        If the lengths differ, ``window_frames`` is even or ``<= order``, ``order`` is
        negative, ``y_m`` (or a used fallback speed) is not finite, a track's rows
        are not contiguous, or frames do not strictly increase within a track.

    Notes
    -----
    Segments of at least ``window_frames`` rows agree with
    ``scipy.signal.savgol_filter(y, window_frames, order, deriv=d, delta=FRAME_S,
    mode="interp")`` applied to each segment alone: bit for bit in the interior, to
    rounding at the edges (about 1e-10 at positions of hundreds of metres; the
    edge fit here is a dot product with ``savgol_coeffs(..., pos=p)``, scipy's a
    ``polyfit``).

    References
    ----------
    .. [1] A. Savitzky and M. J. E. Golay, Analytical Chemistry 36(8), 1627-1639, 1964.
    .. [2] R. W. Schafer, "What is a Savitzky-Golay filter?", IEEE Signal Processing
       Magazine 28(4), 111-117, 2011.
    """
    _check_params(window_frames, order)
    y_in = _as_1d("y_m", y_m)
    track_a = _as_1d("track", track)
    frame_a = _as_1d("frame", frame)
    if not track_a.size == frame_a.size == y_in.size:
        raise ValueError(
            "track, frame and y_m must have the same length, got "
            f"{track_a.size}, {frame_a.size} and {y_in.size}"
        )
    y = y_in.astype(np.float64)
    not_finite = np.flatnonzero(~np.isfinite(y))
    if not_finite.size:
        raise ValueError(
            f"y_m has {not_finite.size} non-finite value(s) (NaN or inf), first at row "
            f"{int(not_finite[0])}"
        )
    fallback = None
    if v_fallback_mps is not None:
        fallback = _as_1d("v_fallback_mps", v_fallback_mps).astype(np.float64)
        if fallback.size != y.size:
            raise ValueError(
                f"v_fallback_mps must have the length of y_m ({y.size}), got {fallback.size}"
            )
    starts, lengths = segment_bounds(track_a, frame_a)

    n_rows = y.size
    out = np.empty((N_DERIVS, n_rows), dtype=np.float64)
    half = window_frames // 2

    # interior: the centred filter over the whole column (what savgol_filter does);
    # rows near a segment edge are wrong here and overwritten below
    for deriv in range(N_DERIVS):
        centred = savgol_coeffs(window_frames, order, deriv=deriv, delta=FRAME_S)
        out[deriv] = convolve1d(y, centred, mode="constant")

    # edges of long segments: the polynomial through the first (last) window
    long_seg = lengths >= window_frames
    if half and np.any(long_seg):
        offsets = np.arange(window_frames)
        head = starts[long_seg][:, None] + offsets
        tail = (starts[long_seg] + lengths[long_seg] - window_frames)[:, None] + offsets
        y_head, y_tail = y[head], y[tail]
        for deriv in range(N_DERIVS):
            matrix = _fit_matrix(window_frames, order, deriv, FRAME_S)
            # one column per evaluated offset p: out[start + p] = y_head @ matrix[p]
            out[deriv, head[:, :half]] = _fit(y_head, matrix[:half], deriv)
            out[deriv, tail[:, -half:]] = _fit(y_tail, matrix[-half:], deriv)

    # short segments: one fit through the whole segment, per distinct length
    short_seg = ~long_seg
    for n in np.unique(lengths[short_seg]).tolist():
        rows = starts[short_seg & (lengths == n)][:, None] + np.arange(n)
        y_rows = y[rows]
        for deriv in range(N_DERIVS):
            matrix = _fit_matrix(n, min(order, n - 1), deriv, FRAME_S)
            out[deriv, rows] = _fit(y_rows, matrix, deriv)

    seg_of_row = np.repeat(np.arange(starts.size), lengths)
    short = short_seg[seg_of_row] if n_rows else np.zeros(0, dtype=bool)
    single = (lengths == 1)[seg_of_row] if n_rows else np.zeros(0, dtype=bool)
    if fallback is not None and np.any(single):
        used = fallback[single]
        if not np.all(np.isfinite(used)):
            row = int(np.flatnonzero(single & ~np.isfinite(fallback))[0])
            raise ValueError(
                f"v_fallback_mps is used at one-row segments and must be finite there; "
                f"row {row} is {fallback[row]}"
            )
        out[1, single] = used
    return SmoothedKinematics(y_m=out[0], v_mps=out[1], a_mps2=out[2], short=short, single=single)
