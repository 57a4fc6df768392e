"""The add-ons' runtime objects (ch. 3, sec. 4.4): the plug-in loop ``v = X (e + z^-m v)``,
``c = F v`` of eq. 3.4/3.9/3.17 one sample per ``step()``, and the bumpless handover between
add-ons. Both follow the runtime protocol ``step(y, r, out=)`` / ``reset()``
(``amb_control.addons.plugin.AddonRuntime``); the add-on node and the offline closed loop run the
same objects."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from amb_control.errors import DesignError
from amb_control.internal_model import InternalModel
from amb_driver.closed_loop import LoopSample
from amb_driver.framework.sample_inputs import SampleAlignedInput

if TYPE_CHECKING:
    import control

    from amb_control.addons.plugin import AddonRuntime


class InversionStage:
    """``c = F v`` one sample per ``step``: the inversion filter every plug-in loop ends in (eq. 3.5,
    6.5), F as one matrix ``[xF'; c] = MF [xF; v]``. ``step(v)`` returns c (a view, valid until the
    next step)."""

    def __init__(self, F: control.StateSpace) -> None:
        p = F.noutputs
        if F.ninputs != p:
            raise DesignError(f"F must be square, got {F.noutputs}x{F.ninputs}")
        AF, BF, CF, DF = (np.asarray(x, float) for x in (F.A, F.B, F.C, F.D))
        self.n = n = AF.shape[0]
        self.p = p
        self._MF = np.ascontiguousarray(np.block([[AF, BF], [CF, DF]]))
        self._xFv = np.zeros(n + p)     # [xF; v]
        self._xFn = np.zeros(n + p)

    def reset(self) -> None:
        self._xFv[:] = 0.0
        self._xFn[:] = 0.0

    def step(self, v: np.ndarray) -> np.ndarray:
        n = self.n
        self._xFv[n:] = v
        np.dot(self._MF, self._xFv, out=self._xFn)
        self._xFv[:n] = self._xFn[:n]
        return self._xFn[n:]


def deliver(c: np.ndarray, out: np.ndarray | None) -> np.ndarray:
    """The runtime protocol's return: ``c`` copied into ``out`` when given, else a copy."""
    if out is None:
        return c.copy()
    out[:] = c
    return out


def tracking_error(y, r, e: np.ndarray) -> np.ndarray:
    """``e = r - y`` into ``e`` (``-y`` without a reference)."""
    if r is None:
        return np.negative(y, out=e)
    return np.subtract(r, y, out=e)


class RepetitiveAddon:
    """Runs ``v = X (e + z^-m v)``, ``c = F v`` one sample per ``step()`` (``amb_control.internal_model``).

    ``step(y_k, r_k)`` returns the correction for sample k+1, computed from data up to k. The state
    is a ring of the last m values of v, a delay line of d samples, X0's state per axis and F's
    state; each step is a few small matrix products.
    """

    def __init__(self, F: control.StateSpace, model: InternalModel) -> None:
        self._F = InversionStage(F)
        p = self._F.p
        self.kind = model.kind
        self.preview = m = model.preview
        self.delay = d = model.delay
        A0, B0, C0, D0 = (np.asarray(x, float) for x in (model.x0.A, model.x0.B, model.x0.C, model.x0.D))
        n0 = A0.shape[0]
        self._M0 = np.ascontiguousarray(np.block([[A0, B0], [C0, D0]]))  # [x0'; v] = M0 [x0; t]
        self._n0, self._nF, self._p = n0, self._F.n, p
        self._v = np.zeros((m + 1, p))   # v_{k-m} .. v_k, ring indexed by k mod (m+1)
        self._s = np.zeros((d, p))       # s_{k-d+1} .. s_k, ring indexed by k mod d
        self._x0t = np.zeros((n0 + 1, p))  # [x0; t] per axis (columns)
        self._x0n = np.zeros((n0 + 1, p))
        self._e = np.zeros(p)
        self.k = 0

    def reset(self) -> None:
        for a in (self._v, self._s, self._x0t, self._x0n):
            a[:] = 0.0
        self._F.reset()
        self.k = 0

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """Take ``y_k`` and ``r_k`` (m); return ``c_{k+1}`` (m). ``sample`` is not needed."""
        k, m, d = self.k, self.preview, self.delay
        e = tracking_error(y, r, self._e)
        ring = self._v
        s = self._s[k % d]
        np.add(e, ring[(k - m) % (m + 1)], out=s)        # s_k = e_k + v_{k-m}
        n0 = self._n0
        self._x0t[n0] = self._s[(k + 1) % d]             # t_{k+1} = s_{k+1-d}
        np.dot(self._M0, self._x0t, out=self._x0n)
        self._x0t[:n0] = self._x0n[:n0]
        v_next = self._x0n[n0]                           # v_{k+1}
        ring[(k + 1) % (m + 1)] = v_next
        self.k = k + 1
        return deliver(self._F.step(v_next), out)


class AddonHandover:
    """Switches add-ons without a bump (sec. 4.4: the add-on is disconnected, the LQGi stays).

    A correction that stops at once leaves the LQGi's integrators holding part of a
    millimetre-sized oscillating integral, a transient several times the LQGi's steady error
    (docs/architecture.md, "Faults and fallbacks", has the figures). So the outgoing add-on keeps
    running and its correction fades out with a raised cosine over ``fade_samples``, while the
    incoming one starts from rest and adds its own. ``None`` is "off". Any runtime object of the
    protocol (``AddonRuntime``) can be handed over, whatever its kind.
    """

    def __init__(self, active: "AddonRuntime | None" = None, fade_samples: int = 200) -> None:
        if fade_samples < 1:
            raise DesignError(f"fade_samples must be >= 1, got {fade_samples}")
        self.active = active
        self.fade_samples = fade_samples
        self._fading: list[list] = []   # [add-on, samples faded so far]
        self._c = None

    @property
    def fading(self) -> bool:
        return bool(self._fading)

    def switch(self, new: "AddonRuntime | None") -> None:
        """From the next step on, ``new`` runs (from rest) and the active one fades out."""
        if self.active is not None:
            self._fading.append([self.active, 0])
        self.active = new

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """``c_{k+1}`` from y_k, r_k and ``sample``, like ``RepetitiveAddon.step``."""
        p = len(y)
        c = out if out is not None else np.zeros(p)
        if self.active is not None:
            self.active.step(y, r, out=c, sample=sample)
        else:
            c[:] = 0.0
        if self._fading:
            n = self.fade_samples
            buf = np.zeros(p) if self._c is None or len(self._c) != p else self._c
            self._c = buf
            for item in self._fading:
                item[1] += 1
                weight = 0.5 * (1.0 + math.cos(math.pi * min(item[1], n) / n))
                item[0].step(y, r, out=buf, sample=sample)
                c += weight * buf
            self._fading = [item for item in self._fading if item[1] < n]
        return c


class AddonCore:
    """The add-on's work for one sample wherever it runs (the lockstep node, the real-time loop's
    process): c_{k+1} from y_k, r_k (matched to k by index) and u_k through the handover, zero
    while nothing is live or fading; a non-finite measurement holds the last correction
    (``refused`` is set for the caller to report) and never reaches an add-on's state."""

    def __init__(self, fade_samples: int, width: int = 4) -> None:
        self.handover = AddonHandover(None, fade_samples)
        self.reference = SampleAlignedInput(width)
        self.c = np.zeros(width)
        self.refused = False
        self.refused_count = 0
        self._zero = np.zeros(width)

    def correct(self, k: int, s, currents) -> np.ndarray:
        """c_{k+1} for sample k (``s``: a sensor sample with ``positions``, ``encoder_angle``,
        ``spin_hz`` and ``injection_hz``) and u_k; the array is reused each sample."""
        self.refused = False
        handover = self.handover
        if handover.active is None and not handover.fading:
            return self._zero
        y = np.asarray(s.positions, dtype=float)
        if not math.isfinite(y.dot(y)):  # NaN or infinity (StabilizerCore.answer)
            self.refused, self.refused_count = True, self.refused_count + 1
            return self.c
        sample = LoopSample(k, s.encoder_angle, s.spin_hz, currents, s.injection_hz)
        return handover.step(y, self.reference.at(k), out=self.c, sample=sample)
