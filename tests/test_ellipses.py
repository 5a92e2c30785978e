"""Dispersion ellipses: the chi-square multiple, a hand example, and a large normal sample's coverage."""

import math

import numpy as np
import pytest

from flipnlp.errors import InputError
from flipnlp.studies.ellipses import dispersion_ellipse, outline, sigma_multiple


def test_the_two_dimensional_multiple_is_not_three_sigma():
    assert sigma_multiple(0.9973) == pytest.approx(3.4393, abs=1e-4)  # #32: "99.73 % needs 3.44 sigma"
    assert sigma_multiple(1 - math.exp(-0.5)) == pytest.approx(1.0, rel=1e-12)  # the 1-sigma ellipse: 39.3 %
    with pytest.raises(InputError, match="`probability`"):
        sigma_multiple(1.0)


def test_four_points_by_hand():
    # mean 0; sample variances (n - 1 = 3): x (1 + 1) / 3, y (4 + 4) / 3, no covariance: the major axis is y
    e = dispersion_ellipse(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]]), 0.9973)
    k = sigma_multiple(0.9973)
    assert e["center"] == pytest.approx([0.0, 0.0], abs=1e-15)
    assert e["semi_axes"] == pytest.approx([k * math.sqrt(8 / 3), k * math.sqrt(2 / 3)], rel=1e-12)
    assert abs(e["angle_deg"]) == pytest.approx(90.0, abs=1e-9)
    assert e["inside"] == 1.0 and e["samples"] == 4
    assert dispersion_ellipse(np.ones((2, 2))) is None  # too few points for a covariance


def test_a_large_normal_sample_fills_its_ellipse_as_stated():
    rng = np.random.default_rng(5)
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    points = rng.multivariate_normal([3.0, -1.0], cov, size=200_000)
    e = dispersion_ellipse(points, 0.9)
    # 200 000 samples: the coverage's standard error is sqrt(0.9 * 0.1 / 2e5) = 7e-4, so 5e-3 is 7 of them
    assert e["inside"] == pytest.approx(0.9, abs=5e-3)
    values, vectors = np.linalg.eigh(cov)
    assert e["semi_axes"] == pytest.approx(sigma_multiple(0.9) * np.sqrt(values[::-1]), rel=1e-2)
    major = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    assert (e["angle_deg"] - major + 90) % 180 - 90 == pytest.approx(0.0, abs=1.0)  # an axis has no sign
    boundary = outline(e, 400)  # every drawn point lies on the ellipse: Mahalanobis distance k
    d = boundary - np.array(e["center"])[:, None]
    inverse = np.linalg.inv(np.cov(points, rowvar=False))
    assert np.einsum("in,ij,jn->n", d, inverse, d) == pytest.approx(sigma_multiple(0.9) ** 2, rel=1e-9)
