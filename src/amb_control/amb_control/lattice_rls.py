"""Multichannel least squares with exponential forgetting in the QR-decomposition lattice form
(sec. 7.3.3, eq. 7.17-7.23): the adaptive FIR filter of RHAC and of the decoupling controller.

The problem of eq. 7.19-7.21: p input channels x(t), q output channels y(t), the regressor
X(t) = [x(t); x(t-1); ...; x(t-N+1)] of ``order`` N taps, and the weights W (N p x q) minimizing
sum_i lambda^(t-i) |y(i) - W' X(i)|^2. The QR algorithm of eq. 7.22 rotates each regressor into a
triangular factor R(t) of the weighted regressor covariance; the lattice (fig. 7.6) does the same
stage by stage on the backward prediction errors, which span the regressor's space one tap at a
time, so a sample costs O(N) in the order instead of the QR's O(N^2).

Every stage is three QR cells, each a p x p triangular factor updated by p Givens rotations of
angle-normalized errors (the error over the square root of the conversion factor's cosines):

- the joint-process cell m: regressor b_m(t), desired the order-m error of y; its output is the
  order-(m+1) error;
- the forward cell m: regressor b_m(t-1), desired the forward error f_m(t); its factor is the
  joint cell's at t-1, so it reuses that cell's stored rotations (the QRD-LSL's saving);
- the backward cell m: regressor f_m(t), desired b_m(t-1); output b_{m+1}(t).

The a posteriori error is the last angle-normalized error times the product of the joint cells'
cosines. The weights (eq. 7.23's back-solve), needed because the controllers apply the filter to a
regressor other than the one it adapts on, come from the cells' coefficients (R^-1 times the
rotated desired columns) and the order updates of the forward and backward predictors:
W_{m+1} = [W_m; 0] + c_m kappa_m, a_{m+1}(t) = [a_m(t); 0] - [0; c_m(t-1)] kappa_f,
c_{m+1}(t) = [0; c_m(t-1)] - [a_m(t); 0] kappa_b.

The numbers are plain Python floats: with p = 4 every array is 4 x 4 or smaller, where a numpy call
costs more than the arithmetic it does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_control.errors import DesignError


@dataclass(frozen=True)
class LatticeSettings:
    """The filter's size and memory: ``channels`` p (inputs), ``outputs`` q, ``order`` N taps,
    ``forgetting`` lambda of eq. 7.21 and ``regularization`` delta, the initial factors delta I
    (a prior of weight delta^2 on each stage's covariance, forgotten like the data)."""

    channels: int = 4
    outputs: int = 4
    order: int = 3
    forgetting: float = 0.999
    regularization: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("channels", "outputs", "order"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 64:
                raise DesignError(f"LatticeSettings.{name}: {value!r}; accepted: an integer in [1, 64]")
        if not (isinstance(self.forgetting, (int, float)) and 0.5 <= self.forgetting <= 1.0):
            raise DesignError(f"LatticeSettings.forgetting: {self.forgetting!r}; accepted: [0.5, 1]")
        if not (isinstance(self.regularization, (int, float)) and 0.0 < self.regularization < 1e3):
            raise DesignError(f"LatticeSettings.regularization: {self.regularization!r}; accepted: (0, 1e3)")


class _Cell:
    """One QR cell (eq. 7.22 for a p-vector regressor): the upper-triangular factor R and the
    rotated desired columns K, both scaled by sqrt(lambda) before each update."""

    __slots__ = ("R", "K", "c", "s", "p", "q")

    def __init__(self, p: int, q: int, delta: float) -> None:
        self.p, self.q = p, q
        self.R = [[delta if i == j else 0.0 for j in range(p)] for i in range(p)]
        self.K = [[0.0] * q for _ in range(p)]
        self.c = [1.0] * p   # the last update's rotations, for a cell that shares this factor
        self.s = [0.0] * p

    def update(self, u: list[float], d: list[float], root_lambda: float) -> float:
        """Rotate the row [u, d] into [sqrt(lambda) R, sqrt(lambda) K]; ``d`` becomes the
        angle-normalized error in place. Returns the product of the rotations' cosines."""
        R, K, p = self.R, self.K, self.p
        cs, ss = self.c, self.s
        u = list(u)
        gamma = 1.0
        for j in range(p):
            Rj = R[j]
            a = root_lambda * Rj[j]
            b = u[j]
            r = math.hypot(a, b)
            c, s = a / r, b / r
            cs[j], ss[j] = c, s
            gamma *= c
            Rj[j] = r
            cl, sl = c * root_lambda, s * root_lambda   # lambda folded into the rotation
            for i in range(j + 1, p):
                x, y = Rj[i], u[i]
                Rj[i] = cl * x + s * y
                u[i] = c * y - sl * x
            Kj = K[j]
            for i, y in enumerate(d):
                x = Kj[i]
                Kj[i] = cl * x + s * y
                d[i] = c * y - sl * x
        return gamma

    def coefficients(self) -> np.ndarray:
        """R^-1 K (p x q): the cell's least-squares coefficients, estimate = coefficients' u."""
        return _upper_solve(self.R, self.K)


class _SharedCell:
    """Rotated desired columns K under another cell's rotations (the forward cell m reuses the
    joint cell m's rotations of the previous sample: the same factor, eq. 7.22 one sample on)."""

    __slots__ = ("K", "q")

    def __init__(self, p: int, q: int) -> None:
        self.q = q
        self.K = [[0.0] * q for _ in range(p)]

    def update(self, rotations: _Cell, d: list[float], root_lambda: float) -> None:
        for Kj, c, s in zip(self.K, rotations.c, rotations.s):
            cl, sl = c * root_lambda, s * root_lambda
            for i, y in enumerate(d):
                x = Kj[i]
                Kj[i] = cl * x + s * y
                d[i] = c * y - sl * x


def _lower_solve(R: list[list[float]], u: list[float]) -> list[float]:
    """R'^-1 u for an upper-triangular R (forward substitution)."""
    v = []
    for i, ui in enumerate(u):
        acc = ui
        for j, vj in enumerate(v):
            acc -= R[j][i] * vj
        v.append(acc / R[i][i])
    return v


def _times(K: list[list[float]], v: list[float]) -> list[float]:
    """K' v."""
    out = [0.0] * len(K[0])
    for Ki, vi in zip(K, v):
        for k, x in enumerate(Ki):
            out[k] += x * vi
    return out


def _upper_solve(R: list[list[float]], K: list[list[float]] | None) -> np.ndarray:
    """R^-1 K for the cell's upper-triangular R (R^-1 itself when K is None)."""
    A = np.triu(np.array(R))
    return np.linalg.inv(A) if K is None else np.linalg.solve(A, np.array(K))


class MultichannelLattice:
    """The QRD least-squares lattice of eq. 7.17-7.23 (module docstring): ``update(x, y)`` per
    sample adapts and returns the a posteriori error; ``filter(x')`` applies the adapted filter to
    another sequence x' (W(t)' X'(t)); ``weights()`` gives W itself when ``keep_weights``."""

    def __init__(self, settings: LatticeSettings = LatticeSettings(), keep_weights: bool = False) -> None:
        self.settings = settings
        p, q, N, delta = settings.channels, settings.outputs, settings.order, settings.regularization
        self._root_lambda = math.sqrt(settings.forgetting)
        self._joint = [_Cell(p, q, delta) for _ in range(N)]
        self._forward = [_SharedCell(p, p) for _ in range(N - 1)]
        self._backward = [_Cell(p, p, delta) for _ in range(N - 1)]
        self._b_before = [[0.0] * p for _ in range(N - 1)]   # angle-normalized b_m(t-1)
        # filter(): the other sequence's backward errors b'_m(t-1) and R_b,m(t-1)^-T b'_m(t-1)
        self._other_b = [[0.0] * p for _ in range(N - 1)]
        self._other_v = [[0.0] * p for _ in range(N - 1)]
        self.keep_weights = keep_weights
        # the backward predictors c_m(t-1) ((m+1) p x p, b_m = c_m' X_{m+1}), for weights()
        self._c_before = [np.vstack([np.zeros((m * p, p)), np.eye(p)]) for m in range(N - 1)]
        self._c_now = [np.vstack([np.zeros((m * p, p)), np.eye(p)]) for m in range(N)]
        self.samples = 0
        self.gamma = 1.0          # the order-N conversion factor's square root (cosines' product)
        self._angle_normalized = [0.0] * q   # the last sample's order-N angle-normalized error

    def set_forgetting(self, forgetting: float) -> None:
        """Change lambda from the next sample on (the memory so far stays as it was weighted)."""
        from dataclasses import replace

        self.settings = replace(self.settings, forgetting=forgetting)   # validated there
        self._root_lambda = math.sqrt(forgetting)

    def update(self, x, y) -> np.ndarray:
        """Take x(t) (p) and y(t) (q); return the a posteriori error y(t) - W(t)' X(t)."""
        p, q = self.settings.channels, self.settings.outputs
        x = np.asarray(x, float).ravel().tolist()
        e = np.asarray(y, float).ravel().tolist()
        if len(x) != p or len(e) != q:
            raise ValueError(f"MultichannelLattice.update: x has {len(x)} channels, y {len(e)}; expected {p} and {q}")
        if not math.isfinite(sum(x) + sum(e)):   # a NaN or an infinity anywhere (inf - inf is NaN)
            raise ValueError("MultichannelLattice.update: x and y must be finite")
        lam = self._root_lambda
        f = x            # angle-normalized f_0(t) = b_0(t) = x(t) (gamma_0 = 1)
        b = x
        gamma = 1.0
        N = self.settings.order
        keep = self.keep_weights
        kappa_f, kappa_b = [], []
        for m in range(N):
            joint = self._joint[m]
            if m < N - 1:
                # the prediction stage from b_m(t-1): forward under the joint cell's last rotations
                # (its factor is R_b,m(t-1)), backward in its own cell
                if keep:
                    kappa_f.append(_upper_solve(joint.R, None))
                f_next = list(f)
                self._forward[m].update(joint, f_next, lam)
                b_next = list(self._b_before[m])
                self._backward[m].update(f, b_next, lam)
                if keep:
                    kappa_f[-1] = kappa_f[-1] @ np.array(self._forward[m].K)
                    kappa_b.append(self._backward[m].coefficients())
                self._b_before[m] = b
            gamma *= joint.update(b, e, lam)
            if m < N - 1:
                f, b = f_next, b_next
        if keep:
            self._predictors(kappa_f, kappa_b)
        self.samples += 1
        self.gamma = gamma
        self._angle_normalized = e
        return np.array(e) * gamma

    @property
    def prior_error(self) -> np.ndarray:
        """The last sample's a priori error y(t) - W(t-1)' X(t) (the angle-normalized error over
        the conversion factor's square root)."""
        return np.array(self._angle_normalized) / self.gamma

    def filter(self, x) -> np.ndarray:
        """W(t)' X'(t): the filter adapted up to this sample applied to the sequence x' given to
        ``filter`` (once per sample, after ``update``), by the lattice's own order recursions run
        on x' with this sample's cells; exact because those recursions take c_m(t-1), and the
        stored b'_m(t-1) is c_m(t-1)' X'_{m+1}(t-1)."""
        f = [float(v) for v in x]
        b = f
        out = [0.0] * self.settings.outputs
        N = self.settings.order
        for m in range(N):
            if m < N - 1:
                b_prev, v_prev = self._other_b[m], self._other_v[m]
                f_next = [fi - gi for fi, gi in zip(f, _times(self._forward[m].K, v_prev))]
                b_next = [bi - gi for bi, gi in zip(b_prev, _times(self._backward[m].K,
                                                                    _lower_solve(self._backward[m].R, f)))]
            v = _lower_solve(self._joint[m].R, b)
            out = [o + g for o, g in zip(out, _times(self._joint[m].K, v))]
            if m < N - 1:
                self._other_b[m], self._other_v[m] = b, v
                f, b = f_next, b_next
        return np.array(out)

    def _predictors(self, kappa_f: list[np.ndarray], kappa_b: list[np.ndarray]) -> None:
        """The order updates of the forward a_m(t) and backward c_m(t) predictors (module docstring)."""
        p = self.settings.channels
        zero = np.zeros((p, p))
        a = np.eye(p)
        c_now = [np.eye(p)]
        for m in range(self.settings.order - 1):
            c_prev = self._c_before[m]
            c_now.append(np.vstack([zero, c_prev]) - np.vstack([a, zero]) @ kappa_b[m])
            a = np.vstack([a, zero]) - np.vstack([zero, c_prev]) @ kappa_f[m]
        self._c_before = c_now[:-1]
        self._c_now = c_now

    def factors(self) -> list[np.ndarray]:
        """Every cell's triangular factor (joint, then backward), for checks."""
        return [np.array(cell.R) for cell in self._joint + self._backward]

    def weights(self) -> np.ndarray:
        """W(t) of eq. 7.20 (N p x q): W_{m+1} = [W_m; 0] + c_m(t) kappa_m(t) (module docstring)."""
        if not self.keep_weights:
            raise ValueError("MultichannelLattice.weights: made without keep_weights")
        p, q = self.settings.channels, self.settings.outputs
        W = np.zeros((0, q))
        for m, cell in enumerate(self._joint):
            W = np.vstack([W, np.zeros((p, q))]) + self._c_now[m] @ cell.coefficients()
        return W
