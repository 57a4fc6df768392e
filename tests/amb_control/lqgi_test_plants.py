"""Small known plants for the amb_control tests (no dependency on the rig).

``toy_amb_plant`` is a rigid rotor on two magnetic bearings with negative stiffness (four
unstable real poles), non-collocated sensors, two lightly damped bending modes per plane at
1.1 and 2.0 kHz, gyroscopic coupling between the planes, a first-order current loop, zero-order
hold at 10 kHz and one sample of computation delay on the currents: the structure of the rig,
small enough to check against by hand.
"""

from __future__ import annotations

import control
import numpy as np

TS = 1e-4


def toy_amb_plant(spin_hz: float = 0.0, amp_bw_hz: float = 3000.0) -> control.StateSpace:
    m, Jt, Jp = 3.0, 0.03, 0.004
    ki, ks = 40.0, 2.0e5
    a = np.array([0.10, -0.12])  # front, rear actuator positions from the centre of mass (m)
    s = np.array([0.13, -0.15])  # sensor positions (m), not collocated
    modes = [(1100.0, 0.004, np.array([0.8, -1.0]), np.array([0.5, -1.2])),
             (2000.0, 0.004, np.array([-0.9, 0.6]), np.array([-1.1, 0.4]))]
    om = 2 * np.pi * spin_hz
    # one plane: generalized coordinates q = [y_cm, theta, q1, q2]
    Phi_a = np.vstack([np.ones(2), a, modes[0][2], modes[1][2]])  # (4 coords, 2 bearings)
    Phi_s = np.vstack([np.ones(2), s, modes[0][3], modes[1][3]])
    M = np.diag([m, Jt, 1.0, 1.0])
    K = np.diag([0.0, 0.0, (2 * np.pi * modes[0][0]) ** 2, (2 * np.pi * modes[1][0]) ** 2])
    C = np.diag([0.0, 0.0, 2 * modes[0][1] * 2 * np.pi * modes[0][0],
                 2 * modes[1][1] * 2 * np.pi * modes[1][0]])
    Kneg = -ks * Phi_a @ Phi_a.T  # bearing negative stiffness acts through the actuator shapes
    # two planes V, W: q = [qV; qW]; gyroscopic coupling on the tilt (and weakly the bending) coords
    Z = np.zeros((4, 4))
    M2 = np.block([[M, Z], [Z, M]])
    K2 = np.block([[K + Kneg, Z], [Z, K + Kneg]])
    G = np.diag([0.0, Jp, 0.3e-3, 0.6e-3]) * om
    C2 = np.block([[C, G], [-G, C]])
    # currents ordered [V13, V24, W13, W24] here, reordered below
    Bf = np.block([[Phi_a, np.zeros((4, 2))], [np.zeros((4, 2)), Phi_a]]) * ki
    Cs = np.block([[Phi_s.T, np.zeros((2, 4))], [np.zeros((2, 4)), Phi_s.T]])
    Minv = np.linalg.inv(M2)
    Am = np.block([[np.zeros((8, 8)), np.eye(8)], [-Minv @ K2, -Minv @ C2]])
    Bm = np.vstack([np.zeros((8, 4)), Minv @ Bf])
    Cm = np.hstack([Cs, np.zeros((4, 8))])
    # reorder channels to V13, W13, V24, W24
    perm = [0, 2, 1, 3]
    Bm, Cm = Bm[:, perm], Cm[perm]
    # current loop: i_actual' = wa (i_cmd - i_actual)
    wa = 2 * np.pi * amp_bw_hz
    A = np.block([[Am, Bm], [np.zeros((4, 16)), -wa * np.eye(4)]])
    B = np.vstack([np.zeros((16, 4)), wa * np.eye(4)])
    Cc = np.hstack([Cm, np.zeros((4, 4))])
    plant_c = control.ss(A, B, Cc, np.zeros((4, 4)))
    plant_d = control.c2d(plant_c, TS, method="zoh")
    delay = control.ss(np.zeros((4, 4)), np.eye(4), np.eye(4), np.zeros((4, 4)), TS)
    return control.series(delay, plant_d)


def not_robust_reason(path) -> str:
    """What the robustness check says of ``path``, the rig's LQGi designed without input weighting,
    with the robust peak the file records (eq. 2.36). Its third digit depends on the machine's
    floating-point kernels (5.81 on one, 5.83 on another), so it is read, not written here; the band
    says what fig. 2.29 shows: T exceeds W_r's bound several times over above the bending modes."""
    from amb_control.stabilizer import load_controller_checked

    peak, hz = load_controller_checked(path).recorded_robust_peak()
    assert 5.0 < peak < 7.0 and 1000.0 < hz < 1300.0, (peak, hz)
    return f"the controller is not robust against W_r (eq. 2.36): robust peak {peak:.3g} at {hz:.4g} Hz, must be below 1"
