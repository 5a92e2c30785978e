"""Touchdown dispersion ellipses: the region a Gaussian fit of the touchdowns gives a stated probability.

For two normal components the region ``(p - mean)ᵀ C⁻¹ (p - mean) <= k²`` holds probability
``P = 1 - exp(-k² / 2)`` (the chi-square law with two degrees of freedom), so ``k = sqrt(-2 ln(1 - P))``:
3.44 standard deviations for 99.73 %, not the one-dimensional 3. The mean and covariance are the
sample's, so the ellipse is an estimate that assumes normality, not a confidence statement; the
share of the touchdowns actually inside it is reported beside it.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.errors import InputError


def sigma_multiple(probability: float) -> float:
    """``k`` of the ellipse holding ``probability`` of a two-dimensional normal law [standard deviations]."""
    if not 0 < probability < 1:
        raise InputError(f"`probability`: must lie in (0, 1), got {probability}")
    return math.sqrt(-2.0 * math.log1p(-probability))


def dispersion_ellipse(points: np.ndarray, probability: float = 0.9973) -> dict | None:
    """The ellipse of ``points`` (n, 2) at ``probability``: ``center``, ``semi_axes`` (major first, in the
    points' units), ``angle_deg`` (of the major axis from the first component), ``inside`` (the share of
    the points within it); None for fewer than three points."""
    points = np.asarray(points, float)
    points = points[np.all(np.isfinite(points), axis=1)]
    k = sigma_multiple(probability)
    if len(points) < 3:
        return None
    center = points.mean(axis=0)
    cov = np.cov(points, rowvar=False)
    values, vectors = np.linalg.eigh(cov)  # ascending
    major = vectors[:, 1]
    deviations = points - center
    distance = np.einsum("ni,ij,nj->n", deviations, np.linalg.pinv(cov), deviations)
    return {
        "probability": probability,
        "sigmas": k,
        "center": center.tolist(),
        "semi_axes": (k * np.sqrt(np.maximum(values[::-1], 0.0))).tolist(),
        "angle_deg": float(np.degrees(np.arctan2(major[1], major[0]))),
        "inside": float(np.mean(distance <= k**2 * (1 + 1e-12))),
        "samples": len(points),
    }


def outline(ellipse: dict, count: int = 120) -> np.ndarray:
    """Points (2, count) on the ellipse's boundary, for drawing."""
    a, b = ellipse["semi_axes"]
    t = np.linspace(0.0, 2.0 * np.pi, count)
    angle = np.radians(ellipse["angle_deg"])
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return rotation @ np.vstack([a * np.cos(t), b * np.sin(t)]) + np.asarray(ellipse["center"])[:, None]
