"""Car park: reach the parking area P1 while avoiding P2 (linear, Gaussian noise)."""

from __future__ import annotations

import numpy as np

from ..geometry import Box
from ..models.noise import GaussianMixture
from ..models.system import LinearSystem
from .base import Case

__all__ = ["CARPARK2D", "carpark_system"]


def carpark_system() -> LinearSystem:
    """``x⁺ = 0.9 x + 0.7 u + w``, ``w ~ N(0, I)``, X = [−10, 10]², U = [−1, 1]²."""
    return LinearSystem(
        0.9 * np.eye(2),
        0.7 * np.eye(2),
        GaussianMixture([1.0], [[0.0, 0.0]], np.eye(2)),
        Box([-10, -10], [10, 10]),
        Box([-1, -1], [1, 1]),
        regions={"p1": Box([4, -3.25], [10, 0]), "p2": Box([4, 0], [10, 3.25])},
        name="carpark2d",
    )


CARPARK2D = Case(
    name="carpark2d",
    description="reach the parking area P1 avoiding P2; x+ = 0.9x + 0.7u + w, w ~ N(0, I)",
    build_system=carpark_system,
    spec="!p2 U p1",
    grid=(200, 200),
    input_levels=(7, 7),
    epsilon=1.005,
    subcells=1,
    x0=[(-8.0, 0.0), (-4.0, -6.0), (0.0, 0.0), (2.0, 5.0), (6.0, -6.0), (7.0, -1.5)],
    horizon=50,
)
