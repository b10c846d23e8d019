"""The controller of a network: one refined controller per subsystem, saved and loaded together (docs/method.md §7).

Each subsystem's controller acts on its own state and reads its predecessors' outputs only
through the real network's wiring (:func:`~subsim.network.closed_loop.simulate_network`);
a :class:`NetworkController` keeps them together with what they were synthesised for, so
that a saved one can be loaded elsewhere and run on the network it belongs to.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path

from ..controller.refined import RefinedController
from ..errors import ModelError
from ..io import check_header, file_digest, header, write_json
from .closed_loop import monte_carlo_network
from .network import Network

__all__ = ["NetworkController"]

#: The file, inside a saved network controller's folder, that lists its subsystems.
INDEX = "network_controller.json"


class NetworkController(Mapping):
    """The refined controllers of a network's subsystems, by name (a read-only mapping).

    Parameters
    ----------
    controllers : mapping of str to RefinedController
        One per subsystem, in the network's order.
    horizon : int
        The horizon H the local guarantees hold for.
    cyclic : bool
        Whether the network's wiring has a cycle (the global bound's form, docs/method.md §7).

    Raises
    ------
    ModelError
        If a controller is not a :class:`~subsim.controller.RefinedController`, there are none, or a
        subsystem is named ``network_controller`` (the index's file name).

    Examples
    --------
    A solved network's controller runs on the network and saves to a folder::

        ctl = solution.controller()
        ctl.monte_carlo(network, {"leader": [1.5, 1.05], "follower": [0.5, 1, 1]}, runs=500)
        ctl.save("runs/platoon/controllers_Theta")
        NetworkController.load("runs/platoon/controllers_Theta")
    """

    def __init__(self, controllers: Mapping[str, RefinedController], *, horizon: int, cyclic: bool):
        if not isinstance(controllers, Mapping) or not controllers:
            raise ModelError("controllers must map each subsystem name to its RefinedController",
                             argument="controllers")
        wrong = [n for n, c in controllers.items() if not isinstance(c, RefinedController)]
        if wrong:
            raise ModelError(f"the controllers of {wrong} are not RefinedControllers", argument="controllers")
        if Path(INDEX).stem in controllers:
            raise ModelError(f"a subsystem may not be named {Path(INDEX).stem!r}: its files would be the index's",
                             argument="controllers")
        self._controllers = dict(controllers)
        self.horizon = int(horizon)
        self.cyclic = bool(cyclic)

    def __getitem__(self, name: str) -> RefinedController:
        try:
            return self._controllers[name]
        except KeyError:
            raise ModelError(f"no controller for subsystem {name!r}; this network controller has "
                             f"{list(self._controllers)}", argument="name") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._controllers)

    def __len__(self) -> int:
        return len(self._controllers)

    def check_network(self, network: Network) -> None:
        """Refuse a network whose subsystems or model classes are not the ones the controllers hold for.

        Parameters
        ----------
        network : Network

        Raises
        ------
        ModelError
            Naming the subsystems that differ, or what differs in a subsystem's model class.
        """
        if not isinstance(network, Network):
            raise ModelError("network must be a Network", argument="network")
        if list(network.subsystems) != list(self._controllers):
            raise ModelError(f"the controllers are for the subsystems {list(self._controllers)}; the network has "
                             f"{list(network.subsystems)}", argument="network")
        for name, sub in network.subsystems.items():
            self._controllers[name].check_model(sub.model)

    def monte_carlo(self, network: Network, x0: Mapping, *, runs: int, horizon: int | None = None, theta=None,
                    rng=None):
        """Estimate ``P(⋀ᵢ ψᵢ)`` of the network under these controllers (:func:`monte_carlo_network`).

        Parameters
        ----------
        network : Network
            The network the controllers were synthesised for (checked).
        x0 : mapping of str to array_like
            Each subsystem's initial state.
        runs : int
        horizon : int, optional
            Steps per run (default the controllers' horizon).
        theta : mapping of str to mapping of str to float, optional
            True parameters of the uncertain subsystems.
        rng : numpy.random.Generator or int, optional

        Returns
        -------
        MonteCarloEstimate
        """
        self.check_network(network)
        return monte_carlo_network(network, self, x0, runs=runs, horizon=self.horizon if horizon is None else horizon,
                                   theta=theta, rng=rng)

    def save(self, folder: str | Path) -> None:
        """Write each controller to ``folder/NAME.npz/.json`` and the index ``folder/network_controller.json``.

        The index lists the subsystems in order with each file's SHA-256, which :meth:`load` checks.

        Parameters
        ----------
        folder : str or Path
            Created if needed.
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = {}
        for name, ctl in self._controllers.items():
            ctl.save(folder / name)
            files[name] = {"file": name, "npz_sha256": file_digest(folder / f"{name}.npz"),
                           "json_sha256": file_digest(folder / f"{name}.json")}
        write_json(folder / INDEX, {**header("NetworkController"), "horizon": self.horizon, "cyclic": self.cyclic,
                                    "subsystems": files})

    @classmethod
    def load(cls, folder: str | Path) -> NetworkController:
        """Read a network controller written by :meth:`save`.

        Parameters
        ----------
        folder : str or Path

        Raises
        ------
        ModelError
            If the index is missing or not a NetworkController's, or a controller's files are
            missing or have other bytes than when they were saved.
        """
        folder = Path(folder)
        index = folder / INDEX
        if not index.exists():
            raise ModelError(f"{folder} holds no {INDEX}: it is not a saved network controller", argument="path")
        meta = json.loads(index.read_text())
        check_header(meta, "NetworkController", index)
        controllers = {}
        for name, entry in meta["subsystems"].items():
            stem = folder / entry["file"]
            for suffix, key in ((".npz", "npz_sha256"), (".json", "json_sha256")):
                path = stem.with_suffix(suffix)
                if not path.exists():
                    raise ModelError(f"{path} (the controller of {name!r}) is missing", argument="path")
                if file_digest(path) != entry[key]:
                    raise ModelError(f"{path} is not the file {index} was saved with (its bytes differ)",
                                     argument="path")
            controllers[name] = RefinedController.load(stem)
        return cls(controllers, horizon=meta["horizon"], cyclic=meta["cyclic"])

    def __repr__(self) -> str:
        return f"NetworkController({list(self._controllers)}, horizon={self.horizon}, cyclic={self.cyclic})"
