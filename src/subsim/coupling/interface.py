r"""Interfaces that cancel the nonlinearity the input reaches (docs/method.md §5.7).

The refined controller knows the state x and the centre x̂ of the related cell, so its
interface may be any function ``u = û + k(x, x̂)`` within the input share it reserves. For
dynamics affine in the input with a constant input matrix, ``f(x, u) = f₀(x) + G u`` at θ̂,
the :class:`CancellingInterface` adds

.. math:: k_c(x, \hat x) = G^+ \big(f_0(\hat x) - f_0(x)\big),

so that ``f₀(x) + G k_c − f₀(x̂) = (I − G G⁺)(f₀(x) − f₀(x̂))``: the rows G reaches cancel
exactly, and only the unmatched part is left for the relation to carry. The controller
evaluates ``k_c`` from x, x̂ and θ̂ alone (the same expressions, bit for bit, after a save and
a load); the uncertain θ enters the proof only through the parametric deviation.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ModelError
from ..models.symbolic import SymbolicDynamics

__all__ = ["CancellingInterface"]


class CancellingInterface:
    """``k_c(x, x̂) = G⁺ (f₀(x̂) − f₀(x))`` for ``f(x, u) = f₀(x) + G u`` at the nominal parameters.

    Parameters
    ----------
    dynamics : SymbolicDynamics
        The model's dynamics.
    theta : mapping of str to float
        The nominal parameters the interface is evaluated at (every parameter of the dynamics).
    external : sequence of int
        The input components the controller sets; the interface acts on them only.

    Attributes
    ----------
    gain : ndarray of shape (n, m)
        ``G = ∂f/∂u`` at θ̂ (constant).
    pinv : ndarray of shape (m_ext, n)
        ``G⁺``, the pseudo-inverse of G's external columns.
    projection : ndarray of shape (n, n)
        ``I − G G⁺``: the rows the interface does not reach.

    Raises
    ------
    ModelError
        If ∂f/∂u depends on x or u at θ̂ (the input matrix is not constant), or the
        interface would reach no row (G = 0).
    """

    def __init__(self, dynamics, theta: Mapping[str, float], external: Sequence[int]):
        if not hasattr(dynamics, "input_gain"):
            raise ModelError("a cancelling interface needs symbolic dynamics (SymbolicDynamics)", argument="dynamics")
        self.dynamics = dynamics
        self.theta = {k: float(v) for k, v in dict(theta).items()}
        self.external = tuple(int(i) for i in external)
        G = dynamics.input_gain(self.theta)
        if G is None:
            raise ModelError("a cancelling interface needs dynamics affine in the input with a constant input "
                             "matrix, f(x, u) = f0(x) + G u, at the nominal parameters", argument="dynamics")
        self.gain = np.asarray(G, dtype=float)
        Gext = self.gain[:, list(self.external)]
        if not np.any(Gext):
            raise ModelError("the controller's inputs reach no row of the dynamics: nothing to cancel",
                             argument="dynamics")
        self.pinv = np.linalg.pinv(Gext)
        self.projection = np.eye(self.gain.shape[0]) - Gext @ self.pinv
        self._zero_input = np.zeros(dynamics.m)

    @property
    def n(self) -> int:
        return self.gain.shape[0]

    def drift(self, x) -> np.ndarray:
        """``f₀(x) = f(x, 0)`` at θ̂.

        Parameters
        ----------
        x : array_like of shape (k, n)
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return self.dynamics(x, np.broadcast_to(self._zero_input, (x.shape[0], len(self._zero_input))),
                             self.theta)

    def correction(self, x, x_hat) -> np.ndarray:
        """``k_c = G⁺ (f₀(x̂) − f₀(x))`` per row, shape (k, m_ext).

        Parameters
        ----------
        x, x_hat : array_like of shape (k, n)
            The states and the centres of their related cells.
        """
        return (self.drift(x_hat) - self.drift(x)) @ self.pinv.T

    def projection_rounding(self, jac_lower, jac_upper) -> np.ndarray:
        """Per unit of ``|e|``, a bound on what the computed ``I − G G⁺`` misses of the exact projection, times ``|J|``.

        The controller's G⁺ is the computed matrix, so ``I − G G⁺`` with it is exact
        algebra; its floating-point evaluation errs by at most ``n u (1 + |G||G⁺|)`` per entry.

        Parameters
        ----------
        jac_lower, jac_upper : ndarray of shape (n, n)
            An enclosure of ``∂f₀/∂x`` over the states the relation reaches.
        """
        Gext = self.gain[:, list(self.external)]
        err = self.n * np.finfo(float).eps * (1.0 + np.abs(Gext) @ np.abs(self.pinv))
        return err @ np.maximum(np.abs(jac_lower), np.abs(jac_upper))

    def correction_rounding(self, x_lower, x_upper, u_lower, u_upper) -> np.ndarray:
        """An absolute bound, per state, on the rounding of ``G k_c = G G⁺ (f₀(x̂) − f₀(x))`` as computed.

        ``k_c`` is computed from values of the size of ``f₀``, not of e: its rounding, about
        ``u |f₀|`` per evaluation and per product, is an absolute error on e⁺, bounded with
        the enclosure of f over the states given and the inputs given and 0 (``drift``
        evaluates f at u = 0), generously: 8 (n + 2) u. It assumes f's expression does not
        cancel terms much larger than f itself (docs/soundness.md says so).

        Parameters
        ----------
        x_lower, x_upper : array_like of shape (n,)
            The states the relation reaches.
        u_lower, u_upper : array_like of shape (m,)
            The input space.

        Raises
        ------
        ModelError
            If f cannot be bounded there.
        """
        u_lower, u_upper = np.minimum(u_lower, 0.0), np.maximum(u_upper, 0.0)
        f_lo, f_hi = self.dynamics.enclosure(x_lower, x_upper, u_lower, u_upper, self.theta)
        size = np.maximum(np.abs(f_lo), np.abs(f_hi))
        if not np.all(np.isfinite(size)):
            raise ModelError("f cannot be bounded over the states the relation reaches: the cancelling interface "
                             "does not apply", argument="model")
        Gext = self.gain[:, list(self.external)]
        return 8 * (self.n + 2) * np.finfo(float).eps * (np.abs(Gext) @ np.abs(self.pinv) @ size + size)

    def to_dict(self) -> dict:
        """JSON-ready: the dynamics' expressions, θ̂ and the external inputs (``from_dict`` rebuilds it)."""
        return {"dynamics": self.dynamics.to_dict(), "theta": self.theta, "external": list(self.external)}

    @classmethod
    def from_dict(cls, data: Mapping) -> CancellingInterface:
        """Rebuild from :meth:`to_dict` (the expressions are parsed again: load only trusted files).

        Parameters
        ----------
        data : mapping
        """
        try:
            return cls(SymbolicDynamics.from_dict(data["dynamics"]), data["theta"], data["external"])
        except KeyError as exc:
            raise ModelError(f"interface dictionary lacks the key {exc}", argument="data") from exc

    def digest(self) -> str:
        """SHA-256 of :meth:`to_dict`: what a relation's seal binds."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def __eq__(self, other) -> bool:
        return isinstance(other, CancellingInterface) and other.digest() == self.digest()

    def __hash__(self) -> int:
        return hash(self.digest())

    def __repr__(self) -> str:
        return f"CancellingInterface(n={self.n}, external={list(self.external)}, theta={self.theta})"
