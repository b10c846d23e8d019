"""Networks of stochastic subsystems (paper §II-A, §III; docs/method.md §5.3, §7).

Structure
    :class:`Subsystem`, :class:`Wire` and :class:`Network`: subsystems, the
    interconnections ``u^{ij} = y^{ji}`` and the bounds C on wired outputs.
Composition of guarantees
    :func:`compose_epsilon`, :func:`compose_delta` (Thm. 1) and
    :func:`global_lower_bound` (Thms. 2–3).
Local synthesis
    :class:`LocalDesign`, :func:`local_synthesis`, :func:`synthesize_network` and
    :class:`NetworkResult` (finite horizon, internal inputs as adversarial levels).
Closed loop
    :func:`simulate_network`, :func:`monte_carlo_network` and :class:`NetworkController`
    (the subsystems' controllers, saved and loaded together).
"""

from .closed_loop import NetworkTrajectories, monte_carlo_network, simulate_network
from .controller import NetworkController
from .local import LocalDesign, LocalResult, NetworkResult, internal_levels, local_synthesis, synthesize_network
from .network import Network, Subsystem, Wire, compose_delta, compose_epsilon, global_lower_bound

__all__ = [
    # structure
    "Wire",
    "Subsystem",
    "Network",
    # composition of guarantees
    "compose_epsilon",
    "compose_delta",
    "global_lower_bound",
    # local synthesis
    "LocalDesign",
    "LocalResult",
    "NetworkResult",
    "internal_levels",
    "local_synthesis",
    "synthesize_network",
    # closed loop
    "NetworkTrajectories",
    "simulate_network",
    "monte_carlo_network",
    "NetworkController",
]
