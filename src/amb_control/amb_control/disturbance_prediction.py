"""The part the two add-ons of ch. 7 share at runtime: the disturbance estimate from the closed
loop's model (sec. 7.2, fig. 7.2) and its adaptive prediction by the multichannel lattice
(``amb_control.lattice_rls``).

G (reference to output, eq. 2.34) is what the add-on's correction runs through, so G's state x^
driven by the corrections is an open-loop observer, and w^_k = (y_k - r_k) - C x^_k is the
disturbance as the LQGi alone would leave it. The lattice adapts on a regressor ``lead`` samples
older than its target and is applied to the newest estimate, so it predicts ``lead`` samples
ahead (``amb_control.rhac``, ``amb_control.decoupling`` say which target and why).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from amb_control.errors import DesignError
from amb_control.lattice_rls import LatticeSettings, MultichannelLattice

#: The settings a running predictor takes in place (``retune``): the others make a new lattice.
IN_PLACE = ("adapt", "forgetting")


class DisturbancePrediction:
    """G's state, the last ``lead`` + 1 estimates and the lattice; ``adapting`` switches the
    adaptation in place (the filter it has goes on predicting: no bump)."""

    def __init__(self, G, lead: int, lattice: LatticeSettings, adapting: bool = True) -> None:
        self._A, self._B, self._C = (np.ascontiguousarray(np.asarray(x, float)) for x in (G.A, G.B, G.C))
        p = self._C.shape[0]
        if lattice.channels != p:
            raise DesignError(f"the lattice has {lattice.channels} channels; G has {p} outputs")
        self.p, self.lead = p, lead
        self.lattice_settings = lattice
        self.lattice = MultichannelLattice(lattice)
        self.adapting = adapting
        self._x = np.zeros(len(self._A))
        self._size = lead + 1
        self._ring = np.zeros((2 * self._size, p))   # w^_{k-lead} .. w^_k, twice over: windows are slices
        self.k = 0
        self.prediction_error = np.zeros(lattice.outputs)
        self.target = np.zeros(lattice.outputs)

    def reset(self) -> None:
        self.lattice = MultichannelLattice(self.lattice_settings)
        self._x[:] = 0.0
        self._ring[:] = 0.0
        self.k = 0

    def estimate(self, y, r) -> np.ndarray:
        """w^_k from y_k and r_k (None: no reference), kept in the ring; returns the window
        w^_{k-lead} .. w^_k (a view, oldest first)."""
        w = np.subtract(y, self._C @ self._x)
        if r is not None:
            w -= r
        i = self.k % self._size
        self._ring[i] = w
        self._ring[i + self._size] = w
        return self._ring[i + 1:i + self._size + 1]

    def predict(self, window: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Adapt on (regressor from ``window[0]``, ``target``) when adapting, then apply the filter
        to the newest estimate: the prediction ``lead`` samples past it."""
        if self.adapting:
            self.prediction_error = self.lattice.update(window[0], target)
            self.target = np.array(target)   # the decoupling's is a view into the ring
        return self.lattice.filter(window[-1])

    def estimates(self) -> dict[str, np.ndarray]:
        """The last target and its a posteriori prediction error, per channel."""
        return {"prediction_target": self.target, "prediction_error": self.prediction_error}

    def advance(self, c_k: np.ndarray) -> np.ndarray:
        """x^_{k+1} = A x^_k + B c_k (c_k: the correction applied at k); returns x^_{k+1}."""
        self._x = self._A @ self._x + self._B @ c_k
        self.k += 1
        return self._x

    def can_retune(self, values: Mapping[str, Any]) -> bool:
        """Whether ``values`` (``adapt``, ``forgetting``, ``order``, ``regularization``) differ from
        the running settings only in ``IN_PLACE`` ones (else a new lattice is needed)."""
        s = self.lattice.settings
        return int(values.get("order", s.order)) == s.order and \
            float(values.get("regularization", s.regularization)) == s.regularization

    def retune(self, values: Mapping[str, Any]) -> None:
        """Take ``values`` in place (``can_retune`` must hold): from the next sample on."""
        if not self.can_retune(values):
            raise DesignError("the lattice's order and regularization cannot change in place")
        if "forgetting" in values:
            self.lattice.set_forgetting(float(values["forgetting"]))
        self.adapting = bool(values.get("adapt", self.adapting))


class PredictiveAddon:
    """What the runtimes of ch. 7 add to the runtime protocol, through their ``prediction``: the
    estimates the add-on node publishes and the in-place switch of adaptation (``can_retune``,
    ``retune``) it asks for."""

    prediction: DisturbancePrediction

    def estimates(self) -> dict[str, np.ndarray]:
        """The lattice's last target and a posteriori prediction error per channel."""
        return self.prediction.estimates()

    def can_retune(self, values: Mapping[str, Any]) -> bool:
        return self.prediction.can_retune(values)

    def retune(self, values: Mapping[str, Any]) -> None:
        self.prediction.retune(values)
