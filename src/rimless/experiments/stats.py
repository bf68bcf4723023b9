"""Statistics over seeds: means with t-distribution confidence intervals, paired comparisons.

The paper reports single runs; here every disturbed number is a mean over seeds with its 95%
confidence interval (paper notes 14), and controllers are compared seed by seed on the same
disturbance sequence (common random numbers), so the paired difference removes the
seed-to-seed variation both controllers share.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class MeanCI:
    """Sample mean with a two-sided t-interval; ``lo``/``hi`` are NaN for fewer than 2 values."""

    mean: float
    lo: float
    hi: float
    std: float
    n: int
    level: float = 0.95

    @property
    def half_width(self) -> float:
        return (self.hi - self.lo) / 2.0

    def as_dict(self, prefix: str = "") -> dict[str, Any]:
        return {f"{prefix}{k}": v for k, v in asdict(self).items() if k != "level"}

    def text(self, fmt: str = ".3f") -> str:
        """``0.158 [0.150, 0.166]`` (or the mean alone when there is no interval)."""
        if not math.isfinite(self.mean):
            return "n/a"
        if not math.isfinite(self.lo):
            return f"{self.mean:{fmt}}"
        return f"{self.mean:{fmt}} [{self.lo:{fmt}}, {self.hi:{fmt}}]"


def _finite(values: Iterable[Any]) -> np.ndarray:
    a = np.array([np.nan if v is None else float(v) for v in values], float)
    return a[np.isfinite(a)]


def mean_ci(values: Iterable[Any], level: float = 0.95) -> MeanCI:
    """Mean and ``level`` confidence interval by the t-distribution (None/NaN values dropped).

    CI = mean +- t_{(1+level)/2, n-1} s / sqrt(n), s the sample standard deviation.
    """
    a = _finite(values)
    n = len(a)
    if n == 0:
        return MeanCI(math.nan, math.nan, math.nan, math.nan, 0, level)
    m = float(a.mean())
    if n < 2:
        return MeanCI(m, math.nan, math.nan, math.nan, n, level)
    s = float(a.std(ddof=1))
    h = float(stats.t.ppf(0.5 + level / 2.0, n - 1)) * s / math.sqrt(n)
    return MeanCI(m, m - h, m + h, s, n, level)


@dataclass(frozen=True)
class PairedComparison:
    """Per-seed difference ``b - a`` over the seeds where both are finite."""

    diff: MeanCI
    t_statistic: float
    t_pvalue: float
    n_positive: int
    n_negative: int
    sign_pvalue: float
    n: int

    def as_dict(self) -> dict[str, Any]:
        out = self.diff.as_dict("diff_")
        out.update(t_statistic=self.t_statistic, t_pvalue=self.t_pvalue,
                   n_positive=self.n_positive, n_negative=self.n_negative,
                   sign_pvalue=self.sign_pvalue, n=self.n)
        return out


def paired(a: Iterable[Any], b: Iterable[Any], level: float = 0.95) -> PairedComparison:
    """Paired t-test and two-sided sign test of ``b - a`` (pairs with a missing value dropped).

    The sign test (exact binomial, ties dropped) needs no normality: with few seeds and
    outliers it is the safer of the two.
    """
    av = np.array([np.nan if v is None else float(v) for v in a], float)
    bv = np.array([np.nan if v is None else float(v) for v in b], float)
    if av.shape != bv.shape:
        raise ValueError(f"paired: a and b must have the same length, got {len(av)}, {len(bv)}")
    ok = np.isfinite(av) & np.isfinite(bv)
    d = bv[ok] - av[ok]
    n = len(d)
    ci = mean_ci(d, level)
    if n >= 2 and np.std(d) > 0:
        t = stats.ttest_rel(bv[ok], av[ok])
        t_stat, t_p = float(t.statistic), float(t.pvalue)
    else:
        t_stat, t_p = math.nan, math.nan
    pos, neg = int(np.sum(d > 0)), int(np.sum(d < 0))
    sign_p = float(stats.binomtest(pos, pos + neg, 0.5).pvalue) if pos + neg > 0 else math.nan
    return PairedComparison(diff=ci, t_statistic=t_stat, t_pvalue=t_p, n_positive=pos,
                            n_negative=neg, sign_pvalue=sign_p, n=n)


__all__ = ["MeanCI", "PairedComparison", "mean_ci", "paired"]
