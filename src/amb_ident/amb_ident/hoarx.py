"""High-order multivariable ARX (eq. 2.7) and its observer-form realization (eq. 2.8).

The rotor is open-loop unstable, so the data come from the stabilized loop. High-order ARX
estimates the Markov parameters of the one-step Kalman predictor (eq. 2.5-2.6),
``A_k = -C (A - LC)^{k-1} L`` and ``B_k = C (A - LC)^{k-1} B`` in the sign convention of eq. 2.7,
which decay because the predictor is stable even when ``A`` is not. With a delay in the loop
(here the one-sample computation delay on the currents, so ``B_0 = 0``) the least-squares
estimate is consistent in closed loop as the order grows [LM96]; no model of the controller or of
the noise is needed.

Least squares. For every sample ``t`` the regression ``y(t)^T = phi(t)^T Theta + e(t)^T`` has the
regressor ``phi(t) = [y(t-1); ...; y(t-N); u(t)?; u(t-1); ...; u(t-N)]`` (``u(t)`` only without
the delay). For 4 outputs, 4 inputs, N = 120 and 50 000 samples the full regressor matrix would be
50 000 x 960 doubles (~380 MB), so it is never formed: rows are built a block at a time with
``numpy.lib.stride_tricks.sliding_window_view`` (a view on the data, no copy until the block is
gathered) and folded into the triangular factor ``R`` of ``[Phi  Y]`` by a blockwise (TSQR-style)
QR update, ``R <- qr([R; [Phi_blk  Y_blk]])``. The memory is one block plus ``R``, and the QR
avoids squaring the condition number as normal equations would. The residual covariance comes
from the same factor (its bottom-right block).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as sla
from numpy.lib.stride_tricks import sliding_window_view

from amb_ident.errors import HoarxError

#: Default ARX order N of eq. 2.7 (sec. 2.3.3: diminishing returns beyond the 120th order).
DEFAULT_ORDER = 120

#: Rows of the regressor gathered at once; the block holds ``max(BLOCK_ROWS, 2 d)`` x ``d`` doubles.
BLOCK_ROWS = 4096

#: Relative size of a diagonal entry of the QR factor below which the regressor counts as rank
#: deficient (then the minimum-norm least-squares solution is taken).
RANK_TOL = 1e-10


@dataclass(frozen=True, eq=False)
class HoarxModel:
    """A high-order ARX model ``y(t) + sum_k A_k y(t-k) = sum_k B_k u(t-k) + e(t)`` (eq. 2.7).

    ``A`` has shape ``(N, p, p)`` with ``A[k-1] = A_k``; ``B`` has shape ``(N + 1, p, m)`` with
    ``B[k] = B_k`` (``B[0]`` is zero when the input delay was imposed). ``residual_covariance``
    is the sample covariance of the one-step prediction error ``e(t)`` (p x p).
    """

    A: np.ndarray
    B: np.ndarray
    order: int
    Ts: float
    input_delay: bool
    residual_covariance: np.ndarray
    n_samples: int  # rows of the least-squares problem (samples with a full regressor)

    @property
    def n_outputs(self) -> int:
        return int(self.A.shape[1])

    @property
    def n_inputs(self) -> int:
        return int(self.B.shape[2])

    def realization(self) -> control.StateSpace:
        """The observer-form state-space model of eq. 2.8 (see ``observer_form_realization``)."""
        return observer_form_realization(self)

    def predict(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions ``y_hat(t)``, ``t = N .. n-1``, from y and u (eq. 2.7).

        Returns shape ``(n - N, p)``; ``y[N:] - predict(y, u)`` are the prediction errors.
        """
        y, u = _as_record(y, u, self.n_outputs, self.n_inputs, self.order)
        Phi = _regressor_rows(y, u, self.order, self.input_delay, 0, y.shape[0] - self.order)
        return Phi @ self._theta()

    def _theta(self) -> np.ndarray:
        """The stacked parameter matrix of the regression ``y(t)^T = phi(t)^T Theta``."""
        rows = [-self.A[k].T for k in range(self.order)]
        first = 0 if not self.input_delay else 1
        rows += [self.B[k].T for k in range(first, self.order + 1)]
        return np.vstack(rows)


def _as_record(y, u, p: int | None, m: int | None, order: int) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    u = u[:, None] if u.ndim == 1 else u
    if y.ndim != 2 or u.ndim != 2:
        raise HoarxError(f"y and u must be 2-D (samples x channels); got {y.ndim}-D and {u.ndim}-D")
    if y.shape[0] != u.shape[0]:
        raise HoarxError(f"y has {y.shape[0]} samples but u has {u.shape[0]}; they must match")
    if p is not None and y.shape[1] != p:
        raise HoarxError(f"y has {y.shape[1]} channels; expected {p}")
    if m is not None and u.shape[1] != m:
        raise HoarxError(f"u has {u.shape[1]} channels; expected {m}")
    if y.shape[0] <= order:
        raise HoarxError(f"a record of {y.shape[0]} samples is not longer than the order {order}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise HoarxError("y and u must be finite (no NaN or inf samples)")
    return y, u


def _regressor_rows(y: np.ndarray, u: np.ndarray, order: int, input_delay: bool,
                    start: int, stop: int) -> np.ndarray:
    """Rows ``phi(t)^T`` for ``t = order + start .. order + stop - 1`` of the regression of eq. 2.7.

    Column layout: ``y(t-1), ..., y(t-N)`` (p each), then ``u(t), u(t-1), ..., u(t-N)`` (m each,
    ``u(t)`` omitted with the input delay). Built from sliding-window views, so only the block
    itself is allocated.
    """
    N = order
    # Window w of yw is y[w : w + N] (shape (p, N) per window); reversed along lags it gives
    # y(t-1) .. y(t-N) for t = w + N.
    yw = sliding_window_view(y, N, axis=0)[start:stop]  # (rows, p, N)
    y_part = yw[:, :, ::-1].transpose(0, 2, 1).reshape(yw.shape[0], -1)
    uw = sliding_window_view(u, N + 1, axis=0)[start:stop]  # window u[w : w+N+1], u(t) last
    u_lags = uw[:, :, ::-1].transpose(0, 2, 1)  # u(t), u(t-1), ..., u(t-N)
    if input_delay:
        u_lags = u_lags[:, 1:, :]
    u_part = u_lags.reshape(uw.shape[0], -1)
    return np.hstack([y_part, u_part])


def _channel_scale(x: np.ndarray) -> np.ndarray:
    s = np.sqrt(np.mean(x**2, axis=0))
    return np.where(s > 0, s, 1.0)


def fit_hoarx(
    y: np.ndarray | Sequence[np.ndarray],
    u: np.ndarray | Sequence[np.ndarray],
    Ts: float,
    order: int = DEFAULT_ORDER,
    *,
    input_delay: bool = True,
    block_rows: int = BLOCK_ROWS,
) -> HoarxModel:
    """Estimate the high-order ARX model of eq. 2.7 by one tall least-squares problem.

    ``y`` (samples x p, the sensors) and ``u`` (samples x m, the plant inputs, i.e. the control
    currents) are one record each, or equal-length sequences of records from separate experiments
    (no regressor spans two records). With ``input_delay`` (the default, matching the rig's
    one-sample computation delay) ``B_0 = 0`` is imposed; this is also what makes the closed-loop
    estimate unbiased [LM96]. The channels are scaled to unit RMS before the fit (and the
    parameters scaled back) so that meters and amperes are weighted alike; the blockwise QR is
    described in the module docstring.
    """
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 1:
        raise HoarxError(f"order = {order!r}: must be a positive integer")
    if not (isinstance(Ts, (int, float)) and np.isfinite(Ts) and Ts > 0):
        raise HoarxError(f"Ts = {Ts!r}: must be a finite sample time > 0 s")
    if not isinstance(block_rows, (int, np.integer)) or block_rows < 1:
        raise HoarxError(f"block_rows = {block_rows!r}: must be a positive integer")
    order = int(order)
    if isinstance(y, np.ndarray) != isinstance(u, np.ndarray):
        raise HoarxError("y and u must both be arrays or both be sequences of records")
    ys, us = ([y], [u]) if isinstance(y, np.ndarray) else (list(y), list(u))
    if len(ys) == 0 or len(ys) != len(us):
        raise HoarxError(
            f"got {len(ys)} output and {len(us)} input records; need as many of each, >= 1"
        )
    first_y, first_u = _as_record(ys[0], us[0], None, None, order)
    p, m = first_y.shape[1], first_u.shape[1]
    records = [_as_record(yi, ui, p, m, order) for yi, ui in zip(ys, us)]
    sy = _channel_scale(np.vstack([r[0] for r in records]))
    su = _channel_scale(np.vstack([r[1] for r in records]))

    n_u_lags = order if input_delay else order + 1
    d = order * p + n_u_lags * m
    n_rows = sum(r[0].shape[0] - order for r in records)
    if n_rows < d + p:
        raise HoarxError(
            f"{n_rows} regression rows for {d} parameters per output: the problem is not tall; "
            f"record more samples or lower the order (sec. 2.3.3 used > 4000 samples)"
        )
    step = max(int(block_rows), 2 * d)
    R = np.zeros((0, d + p))
    for yr, ur in records:
        ys_, us_ = yr / sy, ur / su
        rows = ys_.shape[0] - order
        for start in range(0, rows, step):
            stop = min(start + step, rows)
            Phi = _regressor_rows(ys_, us_, order, input_delay, start, stop)
            block = np.hstack([Phi, ys_[order + start : order + stop]])
            R = np.linalg.qr(np.vstack([R, block]), mode="r")
    if R.shape[0] < d + p:
        R = np.vstack([R, np.zeros((d + p - R.shape[0], d + p))])
    R11, R12, R22 = R[:d, :d], R[:d, d:], R[d:, d:]
    diag = np.abs(np.diag(R11))
    if diag.max() == 0.0:
        raise HoarxError("the data are all zero: nothing to identify")
    if diag.min() > diag.max() * RANK_TOL:
        theta = sla.solve_triangular(R11, R12)  # scaled parameters, (d, p)
    else:
        # Over-parameterized for noise-free data (a minimal MIMO ARX needs fewer lags than N):
        # take the minimum-norm solution, which predicts the data as well as any other.
        theta, *_ = np.linalg.lstsq(R11, R12, rcond=RANK_TOL)
        R22 = R22 if R12.size == 0 else np.vstack([R22, R12 - R11 @ theta])
    rss = R22.T @ R22
    cov = (sy[:, None] * rss * sy[None, :]) / max(n_rows - d, 1)

    A = np.empty((order, p, p))
    for k in range(order):
        blk = theta[k * p : (k + 1) * p].T  # scaled -A_k
        A[k] = -(sy[:, None] * blk / sy[None, :])
    B = np.zeros((order + 1, p, m))
    off = order * p
    for j, k in enumerate(range(1 if input_delay else 0, order + 1)):
        blk = theta[off + j * m : off + (j + 1) * m].T
        B[k] = sy[:, None] * blk / su[None, :]
    return HoarxModel(A=A, B=B, order=order, Ts=float(Ts), input_delay=bool(input_delay),
                      residual_covariance=cov, n_samples=int(n_rows))


def observer_form_realization(arx: HoarxModel) -> control.StateSpace:
    """The ARX model of eq. 2.7 as a discrete state-space model in observer form (eq. 2.8).

    With ``N`` lags and ``p`` outputs the state has ``N p`` entries::

        x(t+1) = [[-A_1, I, 0, ..., 0],        [[B_1 - A_1 B_0],
                  [-A_2, 0, I, ..., 0],         [B_2 - A_2 B_0],
                  ...                     x  +   ...              u
                  [-A_N, 0, 0, ..., 0]]         [B_N - A_N B_0]]
        y(t)   = [I 0 ... 0] x(t) + B_0 u(t)

    The first block column is the ``Gamma`` of eq. 2.8 (the dissertation's ``A_k`` carry the
    opposite sign, eq. 2.6). Its transfer function is exactly ``A(q)^{-1} B(q)`` and its poles
    include the plant's unstable ones, so ``reduction.balanced_truncation`` can take it to a low
    order while keeping them. ``dt`` is the model's sample time.
    """
    if not isinstance(arx, HoarxModel):
        raise HoarxError(f"expected a HoarxModel, got {type(arx).__name__}")
    N, p, m = arx.order, arx.n_outputs, arx.n_inputs
    n = N * p
    Aobs = np.zeros((n, n))
    Aobs[:, :p] = -arx.A.reshape(n, p)
    Aobs[: n - p, p:] = np.eye(n - p)
    B0 = arx.B[0]
    Bobs = (arx.B[1:] - arx.A @ B0).reshape(n, m)
    Cobs = np.zeros((p, n))
    Cobs[:, :p] = np.eye(p)
    return control.ss(Aobs, Bobs, Cobs, B0.copy(), arx.Ts)


def arx_frequency_response(arx: HoarxModel, freqs_hz) -> np.ndarray:
    """``A(z)^{-1} B(z)`` of eq. 2.7 at ``z = exp(j 2 pi f Ts)``, shape (nf, p, m).

    The same response as the observer-form realization (eq. 2.8), from the polynomial sums in
    O(N p^2) per frequency instead of a solve with the N p states.
    """
    f = np.asarray(freqs_hz, dtype=float).ravel()
    zinv = np.exp(-2j * np.pi * f * arx.Ts)
    k = np.arange(1, arx.order + 1)
    powers = zinv[:, None] ** k[None, :]  # (nf, N)
    Az = np.eye(arx.n_outputs)[None] + np.einsum("fk,kij->fij", powers, arx.A)
    Bz = arx.B[0][None] + np.einsum("fk,kij->fij", powers, arx.B[1:])
    return np.linalg.solve(Az, Bz)
