"""Data: learning the parameter box Θ and the noise mixture from transitions (docs/method.md §9)."""

from .identification import (
    LinearFit,
    MixtureFit,
    fit_linear_in_parameters,
    fit_noise_mixture,
    joint_confidence,
    merge_boxes,
)

__all__ = [
    "LinearFit", "fit_linear_in_parameters",
    "MixtureFit", "fit_noise_mixture",
    "merge_boxes", "joint_confidence",
]
