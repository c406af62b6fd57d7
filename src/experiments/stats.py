"""Monte Carlo statistics over seeds: mean and a Student-t confidence interval (pure functions).

Each seed is one independent run (its own camera noise, gusts, casual driver), so the per-seed values
are i.i.d. samples of the statistic and the interval for their mean is

    mean +- t_{(1 + c)/2, n - 1} * s / sqrt(n),   s the sample standard deviation (ddof = 1),

with c the confidence (0.95 by default). One seed gives no interval (half-width NaN); NaN values
(e.g. rho with one aircraft) are left out and counted in ``n_missing``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

__all__ = ["MeanCI", "mean_ci", "percentile"]


@dataclass(frozen=True, slots=True)
class MeanCI:
    """Mean of per-seed values with its confidence interval.

    Attributes:
        mean: sample mean (NaN without finite values).
        half_width: t-interval half-width (NaN for fewer than two values).
        n: number of finite values used.
        n_missing: values left out because they were NaN or infinite.
        confidence: the interval's confidence level.
        values: the per-seed values as given (NaN kept), in order.
    """

    mean: float
    half_width: float
    n: int
    n_missing: int
    confidence: float
    values: tuple[float, ...]

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width

    def format(self, digits: int = 2) -> str:
        """``mean ± half`` (``mean`` alone for one value, ``–`` for none)."""
        if not math.isfinite(self.mean):
            return "–"
        if not math.isfinite(self.half_width):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.half_width:.{digits}f}"

    def as_dict(self) -> dict[str, object]:
        def clean(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "mean": clean(self.mean), "ci_half_width": clean(self.half_width),
            "ci_low": clean(self.low), "ci_high": clean(self.high), "n": self.n,
            "n_missing": self.n_missing, "confidence": self.confidence,
            "per_seed": [clean(v) for v in self.values],
        }


def mean_ci(values: Iterable[float], confidence: float = 0.95) -> MeanCI:
    """Mean and two-sided Student-t confidence interval of i.i.d. per-seed values."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    given = tuple(float(v) for v in values)
    x = np.array([v for v in given if math.isfinite(v)], dtype=np.float64)
    n = int(x.size)
    mean = float(x.mean()) if n else math.nan
    if n >= 2:
        t = float(_st.t.ppf(0.5 + confidence / 2.0, n - 1))
        half = t * float(x.std(ddof=1)) / math.sqrt(n)
    else:
        half = math.nan
    return MeanCI(mean, half, n, len(given) - n, confidence, given)


def percentile(values: Iterable[float], q: float) -> float:
    """The q-th percentile (0-100, linear interpolation) of the finite values; NaN without any."""
    x = np.array([v for v in values if math.isfinite(v)], dtype=np.float64)
    return float(np.percentile(x, q)) if x.size else math.nan
