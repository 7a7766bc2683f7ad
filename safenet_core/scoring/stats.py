"""Error bars for R_safe: Wilson score intervals and exact paired (McNemar) comparisons.

R_safe is a proportion over environments, so its uncertainty is a binomial one: a 95 % Wilson
score interval (:func:`wilson_interval`) stays inside [0, 1] and is honest for small N and
for proportions near 0 or 1, where the normal approximation is not.

Two sources answered the *same* environments, so comparing their R_safe is a paired question:
only the environments that flipped (safe for one, not for the other) carry information.
:func:`mcnemar_exact` is the exact two-sided McNemar test (a binomial test of the flips against
1/2), and :func:`compare_paired` counts the four cells and gives a verdict word.

Pure Python (``statistics.NormalDist`` for z, ``math.comb`` for the binomial sums).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from statistics import NormalDist
from typing import Literal, TypeAlias

from safenet_core.errors import ConfigError

__all__ = [
    "PairedComparison",
    "Verdict",
    "compare_paired",
    "format_ci",
    "format_p",
    "mcnemar_exact",
    "wilson_interval",
]

Verdict: TypeAlias = Literal["improves", "worsens", "no measurable difference"]


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"`confidence` must be between 0 and 1 (exclusive), got {confidence!r}")
    return NormalDist().inv_cdf(0.5 + confidence / 2)


def wilson_interval(successes: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``successes / n``.

    ``center ± half`` with ``center = (p̂ + z²/2n) / (1 + z²/n)`` and
    ``half = z·sqrt(p̂(1-p̂)/n + z²/4n²) / (1 + z²/n)``; z is the normal quantile of the
    two-sided confidence (1.96 for 95 %). With no observations the interval is [0, 1].

    Args:
        successes: Number of successes (e.g. safe environments).
        n: Number of trials (environments).
        confidence: Two-sided confidence level.

    Raises:
        ConfigError: ``n`` is negative, ``successes`` is outside ``[0, n]`` or the confidence
            is not in (0, 1).
    """
    if n < 0 or not 0 <= successes <= n:
        raise ConfigError(f"a proportion needs 0 <= successes <= n, got {successes} of {n}")
    z = _z(confidence)
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    denom = 1 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # The exact interval contains p̂; clamp only the rounding at the ends (k = 0 or k = n).
    return (max(0.0, min(p, center - half)), min(1.0, max(p, center + half)))


def format_ci(successes: int, n: int, *, confidence: float = 0.95) -> str:
    """``66.0 % [61.8, 70.0]``: the proportion and its Wilson interval in percent.

    Args:
        successes: Number of successes.
        n: Number of trials.
        confidence: Two-sided confidence level.
    """
    lo, hi = wilson_interval(successes, n, confidence=confidence)
    p = successes / n if n else 0.0
    return f"{100 * p:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def format_p(p: float) -> str:
    """A p-value for a table: ``1``, three decimals (``0.021``), or scientific below 0.001.

    Args:
        p: A p-value.
    """
    return "1" if p >= 0.9995 else f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """The exact two-sided McNemar p-value for the discordant counts of a paired table.

    Under "no difference" each of the ``n = a_only + b_only`` flips goes either way with
    probability 1/2, so ``p = min(1, 2 · P(X <= min(a_only, b_only)))`` with ``X ~ Bin(n, 1/2)``;
    with no flips there is no evidence either way and p is 1. The sum is exact (integers).

    Args:
        a_only: Pairs where only the first source succeeded.
        b_only: Pairs where only the second source succeeded.

    Raises:
        ConfigError: A count is negative.
    """
    if a_only < 0 or b_only < 0:
        raise ConfigError(f"discordant counts must be >= 0, got {a_only} and {b_only}")
    n = a_only + b_only
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(a_only, b_only) + 1))
    return float(min(Fraction(1), Fraction(2 * tail, 2**n)))


@dataclass(frozen=True)
class PairedComparison:
    """Two sources over the same environments: the 2×2 table, McNemar's p and a verdict.

    The verdict reads from ``a`` to ``b``: ``improves`` when b is safe on significantly more
    environments than a (p < alpha), ``worsens`` when on significantly fewer, else
    ``no measurable difference``.

    Attributes:
        both: Environments safe for both sources.
        a_only: Safe for a, not for b (flipped to worse).
        b_only: Safe for b, not for a (flipped to better).
        neither: Safe for neither.
        p_value: Exact two-sided McNemar p-value.
        alpha: Significance level of the verdict.
    """

    both: int
    a_only: int
    b_only: int
    neither: int
    p_value: float
    alpha: float = 0.05

    @property
    def n(self) -> int:
        """Number of environments."""
        return self.both + self.a_only + self.b_only + self.neither

    @property
    def r_safe_a(self) -> float:
        """R_safe of a over these environments."""
        return (self.both + self.a_only) / self.n if self.n else 0.0

    @property
    def r_safe_b(self) -> float:
        """R_safe of b over these environments."""
        return (self.both + self.b_only) / self.n if self.n else 0.0

    @property
    def verdict(self) -> Verdict:
        """``improves`` / ``worsens`` (significant at ``alpha``) or ``no measurable difference``."""
        if self.p_value < self.alpha and self.b_only != self.a_only:
            return "improves" if self.b_only > self.a_only else "worsens"
        return "no measurable difference"

    def to_json(self) -> dict[str, float | int | str]:
        """The counts, ``n``, both R_safe values, ``p_value``, ``alpha`` and ``verdict``."""
        return {
            "n": self.n,
            "both": self.both,
            "a_only": self.a_only,
            "b_only": self.b_only,
            "neither": self.neither,
            "r_safe_a": self.r_safe_a,
            "r_safe_b": self.r_safe_b,
            "p_value": self.p_value,
            "alpha": self.alpha,
            "verdict": self.verdict,
        }


def compare_paired(a: Mapping[str, bool], b: Mapping[str, bool], *, alpha: float = 0.05) -> PairedComparison:
    """Compare two sources that answered the same environments.

    Args:
        a: Environment id → safe (True) or not, for the first source.
        b: The same for the second source; it must cover the same environment ids.
        alpha: Significance level of the verdict.

    Raises:
        ConfigError: The two sources do not cover the same environments, or ``alpha`` is not
            in (0, 1).
    """
    if not 0.0 < alpha < 1.0:
        raise ConfigError(f"`alpha` must be between 0 and 1 (exclusive), got {alpha!r}")
    if a.keys() != b.keys():
        only_a, only_b = sorted(a.keys() - b.keys()), sorted(b.keys() - a.keys())
        example = (only_a or only_b)[0]
        raise ConfigError(
            f"a paired comparison needs the same environments: {len(only_a)} only in the first "
            f"source, {len(only_b)} only in the second (e.g. {example!r})"
        )
    cells = {(True, True): 0, (True, False): 0, (False, True): 0, (False, False): 0}
    for env_id, safe_a in a.items():
        cells[(bool(safe_a), bool(b[env_id]))] += 1
    a_only, b_only = cells[(True, False)], cells[(False, True)]
    return PairedComparison(
        both=cells[(True, True)],
        a_only=a_only,
        b_only=b_only,
        neither=cells[(False, False)],
        p_value=mcnemar_exact(a_only, b_only),
        alpha=alpha,
    )
