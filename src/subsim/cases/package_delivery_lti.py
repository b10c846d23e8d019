"""Package delivery with linear dynamics and Gaussian noise (DESIGN §10 regions and spec)."""

from __future__ import annotations

import numpy as np

from ..geometry import Box
from ..models.noise import GaussianMixture
from ..models.system import LinearSystem
from .base import Case

__all__ = ["PACKAGE_DELIVERY_LTI", "PACKAGE_DELIVERY_REGIONS", "PACKAGE_DELIVERY_SPEC",
           "package_delivery_lti_system"]

PACKAGE_DELIVERY_REGIONS = {
    "p1": Box([5, -1], [6, 1]),
    "p2": Box([0, -5], [1, 1]),
    "p3": Box([-4, -4], [-2, -3]),
}
PACKAGE_DELIVERY_SPEC = "F(p1 & (!p2 U p3))"


def package_delivery_lti_system() -> LinearSystem:
    """``x⁺ = 0.9 x + u + w``, ``w ~ N(0, 0.2 I)``, X = [−6, 6]², U = [−1, 1]²."""
    return LinearSystem(
        0.9 * np.eye(2),
        np.eye(2),
        GaussianMixture([1.0], [[0.0, 0.0]], 0.2 * np.eye(2)),
        Box([-6, -6], [6, 6]),
        Box([-1, -1], [1, 1]),
        regions=PACKAGE_DELIVERY_REGIONS,
        name="package-delivery-lti",
    )


PACKAGE_DELIVERY_LTI = Case(
    name="package-delivery-lti",
    description="pick up at P1, deliver to P3, restart if P2 is hit; x+ = 0.9x + u + w (linear)",
    build_system=package_delivery_lti_system,
    spec=PACKAGE_DELIVERY_SPEC,
    grid=(400, 400),
    input_levels=(3, 3),
    epsilon=0.075,
    subcells=1,
    x0=[(-4.0, 4.0), (0.0, 0.0), (3.0, 3.0), (5.5, 0.0), (-3.0, -3.5), (2.0, -4.0)],
    horizon=60,
)
