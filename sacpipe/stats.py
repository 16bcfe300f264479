"""Aggregate scores the way rliable does (Agarwal et al. 2021, "Deep Reinforcement Learning at the
Edge of the Statistical Precipice"; ``rliable/metrics.py`` and ``library.py``).

Written here in numpy because rliable is not a dependency: the IQM is the 25% trimmed mean over all
runs and tasks; intervals are percentile bootstraps that resample runs within each task
(stratified); the probability of improvement is the Mann-Whitney U statistic over the two samples,
ties counting a half; the performance profile is the fraction of runs scoring above each τ.
TorchRL's ``bootstrap_estimate`` resamples one dimension and has no probability of improvement.
Scores are rliable's matrix ``(runs, tasks)``; a flat list is one task's runs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

CONFIDENCE = 0.95
REPS = 50_000  # bootstrap resamples of a table's interval (rliable's get_interval_estimates default)
CURVE_REPS = 2_000  # per point of a curve or profile (rliable's create_performance_profile default)
# Below this many seeds a percentile bootstrap CI is too narrow to trust: it never leaves the range
# of the seeds' values (over 2 seeds the 95% CI is exactly their range); rliable's own examples use 5
# or more runs per task.
RELIABLE_SEEDS = 5


def percentile_interval(samples: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The central :data:`CONFIDENCE` interval ``[low, high]`` of bootstrap ``samples`` (percentile method)."""
    return np.percentile(samples, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)], axis=axis)


def _trimmed(scores: np.ndarray) -> np.ndarray:
    """The 25% trimmed mean over the last two axes (runs, tasks): scipy's ``trim_mean(..., 0.25)``."""
    flat = np.sort(scores.reshape(*scores.shape[:-2], -1), axis=-1)
    cut = int(0.25 * flat.shape[-1])
    return flat[..., cut : flat.shape[-1] - cut].mean(-1)


STATISTICS = {"iqm": _trimmed, "mean": lambda scores: scores.mean(axis=(-2, -1))}


def as_scores(values: ArrayLike) -> np.ndarray:
    """``values`` as rliable's score matrix, ``(runs, tasks)``: a flat list is one task's runs."""
    scores = np.asarray(values, dtype=np.float64)
    return scores[:, None] if scores.ndim == 1 else scores


def iqm(values: ArrayLike) -> float:
    """Interquartile mean over all runs and tasks (rliable's ``aggregate_iqm``)."""
    return float(_trimmed(as_scores(values)))


def stratified_resamples(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap copies of ``scores`` ``(runs, tasks)``: each task's runs drawn with
    replacement from that task's own runs (rliable's ``StratifiedBootstrap``)."""
    runs, tasks = scores.shape
    return scores[rng.integers(0, runs, size=(reps, runs, tasks)), np.arange(tasks)]


def interval_estimate(
    values: ArrayLike, statistic: str = "iqm", *, reps: int = REPS, seed: int = 0
) -> tuple[float, float, float] | None:
    """``(estimate, ci_low, ci_high)``: the statistic (``iqm`` or ``mean``) of ``values`` and its
    95% percentile stratified bootstrap interval; the interval is NaN for one run, None for none."""
    scores = as_scores(values)
    if scores.size == 0:
        return None
    reduce = STATISTICS[statistic]
    point = float(reduce(scores))
    if scores.shape[0] < 2:
        return point, float("nan"), float("nan")
    samples = reduce(stratified_resamples(scores, reps, np.random.default_rng(seed)))
    low, high = percentile_interval(samples)
    return point, float(low), float(high)


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks; over leading axes of resamples."""
    greater = (x[..., :, None, :] > y[..., None, :, :]).mean(axis=(-3, -2))
    ties = (x[..., :, None, :] == y[..., None, :, :]).mean(axis=(-3, -2))
    return (greater + ties / 2).mean(-1)


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """The probability that a run of X scores higher than a run of Y on the same task, averaged
    over tasks (rliable's ``probability_of_improvement``: the Mann-Whitney U over ``runs_x × runs_y``)."""
    return float(_improvement(as_scores(x), as_scores(y)))


def improvement_estimate(x: ArrayLike, y: ArrayLike, *, reps: int = REPS, seed: int = 0) -> tuple[float, float, float]:
    """``probability_of_improvement(x, y)`` and its 95% interval, X and Y resampled independently
    (rliable's ``StratifiedIndependentBootstrap``)."""
    x, y = as_scores(x), as_scores(y)
    rng = np.random.default_rng(seed)
    samples = _improvement(stratified_resamples(x, reps, rng), stratified_resamples(y, reps, rng))
    low, high = percentile_interval(samples)
    return probability_of_improvement(x, y), float(low), float(high)


def performance_profile(values: ArrayLike, taus: ArrayLike) -> np.ndarray:
    """The fraction of runs (of all tasks) scoring above each τ (rliable's score distribution)."""
    scores = as_scores(values)
    return (scores[..., None] > np.asarray(taus)).mean(axis=(-3, -2))


def profile_interval(
    values: ArrayLike, taus: ArrayLike, rng: np.random.Generator, *, reps: int = CURVE_REPS
) -> np.ndarray:
    """``[low, high]`` per τ: the 95% stratified bootstrap interval of :func:`performance_profile`."""
    return percentile_interval(performance_profile(stratified_resamples(as_scores(values), reps, rng), taus), axis=0)


def profile_taus(finals: list[float]) -> np.ndarray:
    """The τ axis of the performance profile: the returns' range, padded by 5% on each side so that
    the lowest setting's first step (every seed above τ) and the last drop show."""
    low, high = min(finals), max(finals)
    pad = 0.05 * (high - low) if high > low else max(abs(high), 1.0) * 0.05
    return np.linspace(low - pad, high + pad, 200)
