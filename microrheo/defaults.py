"""Tracking defaults chosen from the data: the mass threshold, the stub filter, the drift test.

:func:`choose_minmass`
    trackpy's ``minmass`` from the mass distribution of features located without a threshold
    in a sample of frames. Noise maxima and beads form two populations in log mass (shot-noise
    maxima have masses of a few times the background noise, beads of the integrated PSF); an
    Otsu split of log10(mass) separates them and the threshold goes in the middle of the gap.
    The split is accepted only when the histogram has a real valley between the two modes
    (valley at most :data:`MAX_VALLEY_RATIO` of the smaller mode); otherwise the distribution is
    called unimodal (all beads, or all noise) and no threshold is applied (the conservative
    choice: no bead is lost; the stub filter and the trajectory checks catch a noise-only video).
:func:`default_min_length`
    The stub filter a microrheologist would use: :data:`DEFAULT_MIN_LENGTH_FRAMES` located
    frames (the trackpy walkthrough's choice), at most a quarter of the video.
:func:`drift_test`
    Whether the ensemble drift is larger than the random walk of the mean of the particles'
    own motion (the mean of N independent walks is itself a walk with 1/N of the variance):
    a variance-ratio (F) test of the drift's increments over non-overlapping windows against
    the particles' own drift-corrected MSD over the same lag divided by the number of particles.

References
----------
N. Otsu, "A threshold selection method from gray-level histograms", IEEE Trans. Syst. Man
Cybern. 9, 62 (1979), doi:10.1109/TSMC.1979.4310076.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from labframe import columns as C

__all__ = [
    "DEFAULT_MIN_LENGTH_FRAMES",
    "DRIFT_FALSE_ALARM",
    "MAX_VALLEY_RATIO",
    "DriftTest",
    "MinmassChoice",
    "choose_minmass",
    "default_min_length",
    "drift_test",
    "otsu_split",
]

#: stub filter default, located frames: a track of N frames gives its lag-1 MSD with a relative
#: error of about sqrt(2 / (N - 1)) (0.29 at 25) and usable lags up to about N / 4; chains of
#: noise maxima linked by chance (probability p < 1 per frame of finding a partner) decay as
#: p^N and do not reach 25 frames
DEFAULT_MIN_LENGTH_FRAMES = 25
#: a histogram valley deeper than this fraction of the smaller mode makes the masses bimodal
MAX_VALLEY_RATIO = 0.2
#: false-alarm probability of the drift test (all its lags together, Bonferroni)
DRIFT_FALSE_ALARM = 0.01
#: frames located without a threshold to choose minmass
N_SAMPLE_FRAMES = 20


# --------------------------------------------------------------------------- minmass


@dataclass(frozen=True)
class MinmassChoice:
    """The mass threshold chosen from the data.

    Attributes
    ----------
    minmass : float
        The threshold (trackpy mass units); 0 when the masses are not bimodal.
    bimodal : bool
    split : float
        The Otsu split of log10 mass, as a mass.
    valley_ratio : float
        Histogram valley between the two modes / the smaller mode (0: an empty gap).
    noise_median, bead_median : float
        Median mass below and above the split.
    n_features, n_frames_sampled : int
    method : str
        How the value was chosen, in words (for the output and the record).
    """

    minmass: float
    bimodal: bool
    split: float
    valley_ratio: float
    noise_median: float
    bead_median: float
    n_features: int
    n_frames_sampled: int
    method: str

    def to_dict(self) -> dict:
        return {
            "minmass": self.minmass,
            "bimodal": self.bimodal,
            "otsu_split_mass": self.split,
            "valley_ratio": self.valley_ratio,
            "max_valley_ratio": MAX_VALLEY_RATIO,
            "noise_median_mass": self.noise_median,
            "bead_median_mass": self.bead_median,
            "n_features_sampled": self.n_features,
            "n_frames_sampled": self.n_frames_sampled,
            "method": self.method,
        }


def otsu_split(values) -> int:
    """Index ``k`` of the Otsu split of sorted ``values``: classes ``[:k]`` and ``[k:]``.

    Maximises the between-class variance ``w0 w1 (mu0 - mu1)^2`` over every split of the
    sorted values (exact, no histogram).

    Parameters
    ----------
    values : (n,) array, sorted ascending, n >= 2
    """
    v = np.asarray(values, dtype=float)
    n = len(v)
    k = np.arange(1, n)
    c = np.cumsum(v)
    mu0 = c[:-1] / k
    mu1 = (c[-1] - c[:-1]) / (n - k)
    between = k * (n - k) * (mu0 - mu1) ** 2
    return int(k[np.argmax(between)])


def _valley_ratio(y: np.ndarray, k: int) -> float:
    """Deepest histogram valley between the two class modes / the smaller mode height."""
    q75, q25 = np.percentile(y, [75, 25])
    width = 2 * (q75 - q25) / len(y) ** (1 / 3)  # Freedman-Diaconis bin width
    if not width > 0:
        width = (y[-1] - y[0]) / 50 or 1.0
    n_bins = int(min(400, max(10, math.ceil((y[-1] - y[0]) / width))))
    h, edges = np.histogram(y, bins=n_bins)
    h = np.convolve(h, np.ones(3) / 3, mode="same")  # 3-bin smoothing against shot noise
    centres = 0.5 * (edges[1:] + edges[:-1])
    split = 0.5 * (y[k - 1] + y[k])
    lo, hi = centres < split, centres >= split
    if not lo.any() or not hi.any():
        return 1.0
    i_lo = int(np.flatnonzero(lo)[np.argmax(h[lo])])
    i_hi = int(np.flatnonzero(hi)[np.argmax(h[hi])])
    peak = min(h[i_lo], h[i_hi])
    if peak <= 0:
        return 1.0
    return float(h[i_lo : i_hi + 1].min() / peak)


def choose_minmass(masses, *, n_frames_sampled: int) -> MinmassChoice:
    """Choose trackpy's ``minmass`` from the masses of features located without a threshold.

    Parameters
    ----------
    masses : array
        trackpy masses of the features of ``n_frames_sampled`` frames (``minmass = 0``).
    n_frames_sampled : int

    Returns
    -------
    MinmassChoice
        Bimodal masses: the threshold is the geometric middle of the gap between the noise
        class's 99th percentile and the bead class's 1st percentile (the Otsu split where those
        overlap). Otherwise 0 (no threshold), said in ``method``.
    """
    m = np.asarray(masses, dtype=float)
    m = np.sort(m[np.isfinite(m) & (m > 0)])
    n = len(m)
    nf = max(int(n_frames_sampled), 1)
    if n < 20:
        return MinmassChoice(
            0.0, False, math.nan, math.nan, math.nan, math.nan, n, nf,
            f"too few features ({n}) in {nf} sampled frames to choose a mass threshold: none "
            "applied",
        )  # fmt: skip
    y = np.log10(m)
    k = otsu_split(y)
    split = float(10 ** (0.5 * (y[k - 1] + y[k])))
    ratio = _valley_ratio(y, k)
    lower, upper = m[:k], m[k:]
    noise_med, bead_med = float(np.median(lower)), float(np.median(upper))
    # the upper class must be a population of beads, not a few bright outliers
    enough = len(upper) >= max(5, nf)
    bimodal = ratio <= MAX_VALLEY_RATIO and enough
    if bimodal:
        top, bottom = float(np.percentile(lower, 99)), float(np.percentile(upper, 1))
        thr = math.sqrt(top * bottom) if top < bottom else split
        method = (
            f"masses of {n} features in {nf} sampled frames are bimodal in log mass (noise "
            f"median {noise_med:.4g}, beads median {bead_med:.4g}; histogram valley "
            f"{ratio:.2f} of the smaller mode <= {MAX_VALLEY_RATIO}): minmass {thr:.4g}, the "
            "geometric middle of the gap (Otsu split of log mass)"
        )
        return MinmassChoice(thr, True, split, ratio, noise_med, bead_med, n, nf, method)
    why = (
        f"histogram valley {ratio:.2f} of the smaller mode > {MAX_VALLEY_RATIO}"
        if ratio > MAX_VALLEY_RATIO
        else f"only {len(upper)} features above the Otsu split"
    )
    method = (
        f"masses of {n} features in {nf} sampled frames are not bimodal ({why}; Otsu split "
        f"{split:.4g}, medians {noise_med:.4g} / {bead_med:.4g}): no mass threshold applied "
        "(minmass 0; give --minmass to set one)"
    )
    return MinmassChoice(0.0, False, split, ratio, noise_med, bead_med, n, nf, method)


def sample_frame_indices(n_frames: int, n_sample: int = N_SAMPLE_FRAMES) -> np.ndarray:
    """Up to ``n_sample`` frame indices spread evenly over ``0 .. n_frames - 1``."""
    if n_frames <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.linspace(0, n_frames - 1, min(n_sample, n_frames)).round().astype(np.int64))


# --------------------------------------------------------------------------- stub filter


def default_min_length(n_frames: int) -> int:
    """The default stub filter, frames: 25, at most a quarter of the video, at least 2."""
    return int(min(DEFAULT_MIN_LENGTH_FRAMES, max(2, int(n_frames) // 4)))


# --------------------------------------------------------------------------- drift


@dataclass(frozen=True)
class DriftTest:
    """Is the ensemble drift more than the random walk of the mean of N particles?

    Attributes
    ----------
    significant : bool or None
        None when it cannot be tested (fewer than 2 particles at a time, or too few frames).
    p_value : float
        Smallest p-value over the lags times the number of lags (Bonferroni).
    ratio : float
        At the longest lag tested: the drift's mean squared increment / the one expected from
        the particles' own motion (about 1 without drift).
    n_eff : float
        Harmonic mean number of particles per frame step.
    lags : list of dict
        Per lag (frames): ``lag_frames``, ``ratio``, ``p_value``, ``n_windows``, ``dof``.
    false_alarm : float
    reason : str
        The outcome in words.
    """

    significant: bool | None
    p_value: float
    ratio: float
    n_eff: float
    lags: list = field(default_factory=list)
    false_alarm: float = DRIFT_FALSE_ALARM
    reason: str = ""

    def to_dict(self) -> dict:
        return {
            "significant": self.significant,
            "p_value": self.p_value,
            "ratio": self.ratio,
            "n_eff": self.n_eff,
            "false_alarm": self.false_alarm,
            "lags": self.lags,
            "method": "F test of the ensemble drift's increments over non-overlapping windows "
            "against the particles' drift-corrected per-axis MSD at that lag / N_eff",
            "reason": self.reason,
        }


def _corrected_msd_1axis(part, frame, xyz, drift_at, lag):
    """Per-axis MSD of drift-corrected positions at ``lag`` frames and the pairs per particle."""
    key = part.astype(np.int64) * (int(frame.max()) + lag + 2) + frame.astype(np.int64)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    j = np.searchsorted(ks, key + lag)
    j = np.minimum(j, len(ks) - 1)
    hit = ks[j] == key + lag
    if not hit.any():
        return math.nan, np.zeros(0)
    a = np.flatnonzero(hit)
    b = order[j[hit]]
    c = xyz - drift_at
    d2 = np.sum((c[b] - c[a]) ** 2, axis=1)
    _, per_particle = np.unique(part[a], return_counts=True)
    return float(np.mean(d2) / xyz.shape[1]), per_particle


def drift_test(
    tracks: pd.DataFrame, pos_columns, scale_um, *, false_alarm: float = DRIFT_FALSE_ALARM
) -> DriftTest:
    """Test whether the ensemble drift exceeds the random walk of the ensemble mean.

    Under "no common drift" the ensemble-mean displacement over a window of ``L`` frames has
    per-axis variance ``MSD_1(L) <1/N_k>`` (``MSD_1`` the particles' own per-axis MSD at lag
    ``L``, ``N_k`` the particles in each frame step of the window; exact for diffusion and for
    a constant set of particles). The statistic, per lag ``L`` (the whole span, a half, a
    quarter, an eighth), is the mean over non-overlapping windows and axes of
    ``(drift increment)^2 / variance``; it is F-distributed with (windows x axes, axes x
    independent displacements) degrees of freedom. The drift is significant when the smallest
    p-value times the number of lags is below ``false_alarm``.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, frame`` and ``pos_columns``.
    pos_columns : list of str
    scale_um : list of float
        um per unit of each position column.
    false_alarm : float

    Returns
    -------
    DriftTest
    """
    from scipy import stats

    part = tracks[C.PARTICLE].to_numpy()
    frame = tracks[C.FRAME].to_numpy().astype(np.int64)
    xyz = tracks[list(pos_columns)].to_numpy(dtype=np.float64) * np.asarray(scale_um)[None, :]
    if len(tracks) < 3:
        return DriftTest(None, math.nan, math.nan, math.nan, reason="too few positions to test")
    f0, f1 = int(frame.min()), int(frame.max())
    span = f1 - f0
    order = np.lexsort((frame, part))
    p, f, x = part[order], frame[order], xyz[order]
    pair = (p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1)
    steps = (x[1:] - x[:-1])[pair]
    at = f[1:][pair] - f0  # step k goes from frame f0 + k - 1 to f0 + k
    n_k = np.bincount(at, minlength=span + 1).astype(float)
    sums = np.zeros((span + 1, x.shape[1]))
    np.add.at(sums, at, steps)
    mean_step = np.divide(sums, n_k[:, None], out=np.zeros_like(sums), where=n_k[:, None] > 0)
    drift = np.cumsum(mean_step, axis=0)  # drift[i] at frame f0 + i
    used = n_k[1:] > 0
    if span < 2 or not used.any():
        return DriftTest(None, math.nan, math.nan, math.nan, reason="too few frame steps")
    n_eff = float(1.0 / np.mean(1.0 / n_k[1:][used]))
    if n_eff < 2:
        return DriftTest(
            None, math.nan, math.nan, n_eff,
            reason=f"about {n_eff:.2g} particle per frame: drift cannot be told from motion",
        )  # fmt: skip
    inv_n = np.where(n_k > 0, 1.0 / np.maximum(n_k, 1), 0.0)
    cum_inv = np.concatenate([[0.0], np.cumsum(inv_n[1:])])  # cum_inv[i] = sum_{k<=i} 1/N_k
    drift_at = drift[frame - f0]
    lags = sorted({span // 2**j for j in range(4) if span // 2**j >= 1}, reverse=True)
    rows = []
    for L in lags:
        msd1, per_particle = _corrected_msd_1axis(part, frame, xyz, drift_at, L)
        if not (np.isfinite(msd1) and msd1 > 0):
            continue
        msd1 /= 1.0 - 1.0 / n_eff  # subtracting the mean removed 1/N of the variance
        starts = np.arange(0, span - L + 1, L)
        inc = drift[starts + L] - drift[starts]
        var = msd1 * (cum_inv[starts + L] - cum_inv[starts]) / L
        ok = var > 0
        if not ok.any():
            continue
        stat = float(np.mean(inc[ok] ** 2 / var[ok, None]))
        dof1 = int(ok.sum()) * x.shape[1]
        dof2 = max(1, int(np.sum(np.maximum(per_particle // L, 1)))) * x.shape[1]
        pv = float(stats.f.sf(stat, dof1, dof2))
        rows.append(
            {"lag_frames": int(L), "ratio": stat, "p_value": pv, "n_windows": int(ok.sum()),
             "dof": [dof1, dof2]}
        )  # fmt: skip
    if not rows:
        return DriftTest(None, math.nan, math.nan, n_eff, reason="no lag could be tested")
    p_min = min(1.0, min(r["p_value"] for r in rows) * len(rows))
    sig = p_min < false_alarm
    ratio = rows[0]["ratio"]
    net = drift[-1]
    net_txt = ", ".join(f"{v:.3g}" for v in net)
    reason = (
        f"ensemble drift ({net_txt}) um over {span} frames is {ratio:.3g}x the random walk of "
        f"the mean of ~{n_eff:.3g} particles (p = {p_min:.2g} "
        f"{'<' if sig else '>='} {false_alarm:g})"
    )
    return DriftTest(sig, p_min, ratio, n_eff, rows, false_alarm, reason)
