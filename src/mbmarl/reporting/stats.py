"""The statistics every report rules by: paired and unpaired two-sample tests, Holm's
correction over a family of comparisons, a trend over an ordered factor, and time to the
source with the failures counted.

Which test: where two cells share their seeds (the same data set, behaviors and evaluation
starts per seed), the per-seed values are pairs and :func:`paired` is used (paired t, with the
Wilcoxon signed-rank test beside it); only samples that share no seeds get :func:`welch`.
A family of claims is ruled on Holm-adjusted p-values (:func:`holm`), reported beside the raw
ones. A verdict is decided by the paired t-test's adjusted p (the Wilcoxon p is reported as a
check that the answer does not hang on normality: with 10 seeds its smallest two-sided p is
0.002).

Time to the source: the mean over successful agents alone favours a controller that succeeds
only from easy starts, so :func:`censored_steps` counts a failed agent at the step limit, and
:func:`survival` gives OTTO's f(t), the fraction of agents that have not found the source by
step t (failures never leave it).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

ALPHA = 0.05


def _clean(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def _mean(x) -> float | None:
    return float(np.mean(x)) if len(x) else None


def verdict(a_mean, b_mean, p, alpha: float = ALPHA) -> str:
    """``"reproduced"`` (A above B at ``alpha``), ``"not reproduced"`` (below) or
    ``"inconclusive"``; ``p`` is the adjusted p where there is a family."""
    if p is None or a_mean is None or b_mean is None or not p < alpha:
        return "inconclusive"
    return "reproduced" if a_mean > b_mean else "not reproduced"


def _ttest(fn, *args, **kw) -> float:
    with warnings.catch_warnings():  # nearly equal samples: the p-value says so already
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(fn(*args, **kw).pvalue)


def welch(a, b, what: str = "") -> dict:
    """Welch's unpaired t-test of A against B (``None`` values dropped); for samples that
    share no seeds."""
    a, b = _clean(a), _clean(b)
    a, b = a[~np.isnan(a)], b[~np.isnan(b)]
    row = {"comparison": what, "test": "Welch t (unpaired)", "a_mean": _mean(a),
           "b_mean": _mean(b), "n": [len(a), len(b)], "p": None}
    if len(a) < 2 or len(b) < 2:
        return row
    if np.std(a) == 0 and np.std(b) == 0:
        row["p"] = 0.0 if np.mean(a) != np.mean(b) else 1.0
    else:
        row["p"] = _ttest(stats.ttest_ind, a, b, equal_var=False)
    return row


def paired(a, b, what: str = "") -> dict:
    """The paired t-test of A against B over seeds (``a[i]`` and ``b[i]`` from seed i; a
    pair with ``None`` on either side is dropped), the Wilcoxon signed-rank p beside it, and
    how many seeds A won, lost and tied."""
    a, b = _clean(a), _clean(b)
    if not len(a) or not len(b):  # one side has no values at all (a controller not run)
        a, b = (np.full(max(len(a), len(b)), np.nan),) * 2
    if len(a) != len(b):
        raise ValueError(f"paired samples must have one value per seed each: {len(a)} vs {len(b)}")
    keep = ~(np.isnan(a) | np.isnan(b))
    a, b = a[keep], b[keep]
    d = a - b
    row = {"comparison": what, "test": "paired t", "a_mean": _mean(a), "b_mean": _mean(b),
           "n": [len(a), len(b)], "mean_difference": _mean(d),
           "wins": int((d > 0).sum()), "losses": int((d < 0).sum()), "ties": int((d == 0).sum()),
           "p": None, "p_wilcoxon": None}
    if len(d) < 2:
        return row
    if np.std(d) == 0:  # every seed moved by the same amount: t is undefined
        row["p"] = 0.0 if d[0] != 0 else 1.0
    else:
        row["p"] = _ttest(stats.ttest_rel, a, b)
    if np.any(d != 0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ties and zeros: scipy falls back and says so
            row["p_wilcoxon"] = float(stats.wilcoxon(d, zero_method="wilcox").pvalue)
    else:
        row["p_wilcoxon"] = 1.0
    return row


def non_inferior(a, b, margin: float, what: str = "") -> dict:
    """The one-sided paired t-test of H0: mean(A - B) <= -margin against H1: mean(A - B) >
    -margin (a small p: A is not worse than B by ``margin`` or more), with :func:`paired`'s
    means and counts, and the Wilcoxon signed-rank p of the same one-sided question."""
    row = {**paired(a, b, what), "margin": margin,
           "test": f"paired t, one-sided (H0: A - B <= -{margin})", "p": None, "p_wilcoxon": None}
    a, b = _clean(a), _clean(b)
    keep = ~(np.isnan(a) | np.isnan(b)) if len(a) == len(b) else np.zeros(0, bool)
    d = a[keep] - b[keep] + margin  # H0: mean(d) <= 0
    if len(d) < 2:
        return row
    if np.std(d) == 0:  # every seed moved by the same amount: t is undefined
        row["p"] = 0.0 if d[0] > 0 else 1.0
    else:
        row["p"] = float(stats.ttest_1samp(d, 0.0, alternative="greater").pvalue)
    if np.any(d != 0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ties and zeros: scipy falls back and says so
            row["p_wilcoxon"] = float(stats.wilcoxon(d, zero_method="wilcox",
                                                     alternative="greater").pvalue)
    else:
        row["p_wilcoxon"] = 1.0
    return row


def compare(a, b, what: str = "", same_seeds: bool = True) -> dict:
    """:func:`paired` where the two samples share their seeds, else :func:`welch`."""
    return paired(a, b, what) if same_seeds else welch(a, b, what)


def holm(ps) -> list[float | None]:
    """Holm's step-down adjusted p-values (``None`` stays ``None`` and is not counted)."""
    idx = [i for i, p in enumerate(ps) if p is not None]
    m = len(idx)
    out: list[float | None] = [None] * len(ps)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: ps[i])):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out


def rule_family(rows: list[dict], alpha: float = ALPHA) -> list[dict]:
    """The rows of one family of comparisons with ``p_holm`` and a ``verdict`` on it."""
    adjusted = holm([r.get("p") for r in rows])
    return [{**r, "p_holm": q, "verdict": verdict(r.get("a_mean"), r.get("b_mean"), q, alpha)}
            for r, q in zip(rows, adjusted, strict=True)]


def trend(levels, per_level, what: str = "") -> dict:
    """A monotone trend over an ordered factor (the number of behaviors, the budget): per
    seed, the least-squares slope of the value on ``levels``; then a one-sample t-test of the
    slopes against 0 (the seeds are the replicates, so the design stays paired).
    ``per_level[j][i]``: seed i's value at ``levels[j]``; a seed missing any level is dropped."""
    x = np.asarray(levels, float)
    y = np.array([_clean(v) for v in per_level], float)  # [levels, seeds]
    if y.ndim != 2 or y.shape[0] != len(x) or len(x) < 2:
        raise ValueError("trend needs one list of per-seed values for each of >= 2 levels")
    y = y[:, ~np.isnan(y).any(axis=0)]
    xc = x - x.mean()
    slopes = (xc[:, None] * (y - y.mean(axis=0))).sum(axis=0) / (xc**2).sum()
    row = {"comparison": what, "test": "per-seed slope, one-sample t", "levels": list(levels),
           "means": [float(v) for v in y.mean(axis=1)] if y.shape[1] else [None] * len(x),
           "slope": _mean(slopes), "n": int(len(slopes)), "p": None,
           "a_mean": _mean(slopes), "b_mean": 0.0}
    if len(slopes) >= 2:
        if np.std(slopes) == 0:
            row["p"] = 0.0 if slopes[0] != 0 else 1.0
        else:
            row["p"] = _ttest(stats.ttest_1samp, slopes, 0.0)
    return row


def censored_steps(success, steps, limit: int) -> float:
    """The mean steps to the source over every agent of every trial, a failed agent counted
    at the step ``limit`` (a lower bound on its true time: it is reported as such)."""
    success, steps = np.asarray(success, bool), np.asarray(steps, float)
    return float(np.where(success, steps, limit).mean())


def survival(success, steps, limit: int, points: int = 21) -> dict:
    """OTTO's f(t): the fraction of agents that have not found the source by step t, at
    ``points`` steps from 0 to ``limit`` (a failed agent never leaves it)."""
    success, steps = np.asarray(success, bool).ravel(), np.asarray(steps, float).ravel()
    t = np.linspace(0, limit, points)
    found = np.where(success, steps, math.inf)
    f = (found[None, :] > t[:, None]).mean(axis=1) if found.size else np.ones_like(t)
    return {"t": [float(v) for v in t], "f": [float(v) for v in f]}
