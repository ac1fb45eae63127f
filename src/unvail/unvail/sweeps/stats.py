"""The statistics of a sweep: Student's t quantiles and intervals, and ``summary.csv``.

``t_quantile`` inverts the t CDF (the regularised incomplete beta function, by a continued
fraction) by bisection, so neither numpy nor scipy is needed; ``summarise`` gives, per cell,
policy and metric, the mean with its t-interval and the paired difference against the expert.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from .sweep_cells import SUMMARY_METRICS

__all__ = ["SUMMARY_COLUMNS", "summarise", "t_quantile", "t_interval"]


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the regularised incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x)
          + b * math.log1p(-x))
    front = math.exp(ln)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def _t_cdf(t: float, df: float) -> float:
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t distribution with ``df`` degrees of freedom (the
    normal's for ``df = inf``), by bisection on the CDF (numpy and scipy not needed)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p = {p} must lie in (0, 1)")
    if not df > 0:
        raise ValueError(f"t_quantile: df = {df} must be > 0")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    if p == 0.5:
        return 0.0
    cdf: Callable[[float], float] = (
        (lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))) if math.isinf(df)
        else (lambda x: _t_cdf(x, df)))
    lo, hi = 0.0, 1.0
    while cdf(hi) < p:
        lo, hi = hi, hi * 2.0
        if hi > 1e12:
            return math.inf
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def t_interval(values: Sequence[float], confidence: float = 0.95
               ) -> tuple[float, float, float]:
    """``(mean, low, high)``: the mean and its two-sided t-interval (nan bounds for n < 2)."""
    v = [float(x) for x in values if not math.isnan(float(x))]
    n = len(v)
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = math.fsum(v) / n
    if n < 2:
        return mean, math.nan, math.nan
    sd = math.sqrt(math.fsum((x - mean) ** 2 for x in v) / (n - 1))
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


SUMMARY_COLUMNS = ("cell", "rates", "load", "policy", "metric", "n", "mean", "ci_low",
                   "ci_high", "expert_mean", "difference", "difference_ci_low",
                   "difference_ci_high", "relative_difference", "relative_ci_low",
                   "relative_ci_high", "significant")


def summarise(rows: Sequence[dict[str, Any]], policies: Sequence[str],
              metrics: Sequence[str] = tuple(SUMMARY_METRICS), confidence: float = 0.95
              ) -> list[dict[str, Any]]:
    """Per cell, policy and metric: the mean over runs with its t-interval, and the mean paired
    difference against the expert (policy minus expert, run by run) with its t-interval; the
    relative difference and its interval divide those by the expert's mean (nan when it is 0).
    ``significant`` is 1 when the difference's interval excludes 0."""
    cells: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(r["cell"], []).append(r)
    out = []
    for key, crow in cells.items():
        expert = {r["run"]: r for r in crow if r["policy"] == "expert"}
        for pol in policies:
            mine = {r["run"]: r for r in crow if r["policy"] == pol}
            if not mine:
                continue
            first = next(iter(mine.values()))
            paired = sorted(mine.keys() & expert.keys())
            for m in metrics:
                mean, lo, hi = t_interval([mine[k][m] for k in sorted(mine)], confidence)
                em = (math.fsum(float(expert[k][m]) for k in paired) / len(paired)
                      if paired else math.nan)
                d, dlo, dhi = t_interval([float(mine[k][m]) - float(expert[k][m])
                                          for k in paired], confidence)
                scale = abs(em) if em and not math.isnan(em) else math.nan
                sig = (int(dlo > 0 or dhi < 0) if not (math.isnan(dlo) or math.isnan(dhi))
                       else 0)
                out.append({"cell": key, "rates": first["rates"], "load": first["load"],
                            "policy": pol, "metric": m, "n": len(mine), "mean": mean,
                            "ci_low": lo, "ci_high": hi, "expert_mean": em, "difference": d,
                            "difference_ci_low": dlo, "difference_ci_high": dhi,
                            "relative_difference": d / scale, "relative_ci_low": dlo / scale,
                            "relative_ci_high": dhi / scale, "significant": sig})
    return out
