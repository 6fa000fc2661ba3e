"""Linear model at hover (the paper's missing eq. 10) and the LQR velocity controller.

A (6x6), B (6x2) for x = [theta phi q p u v], u = [lat lon] come from a central-difference Jacobian of the
nonlinear plant at its hover trim. The LQR is designed in DISCRETE time for the zero-order-hold model at the
control rate (the controller runs at 50 Hz, so the discrete design is the one the loop actually executes), with
the actuation delay (a command computed at tick k is applied from tick k + delay) as extra states:
K = dlqr(Az, Bz, diag(Q, 0), R) with Q = diag(1, 1, 0.1, 0.1, 1, 1), R = 10 I (docs/model.md §7). Run
`python -m services.onboard.linear` to print A, B, the eigenvalues and the gains.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services import diskcache
from services.plant.model import Helicopter
from services.state import CONTROL_NAMES, N_STATE, State, indices

# The paper's 6-state model in the 12-state plant, and its two inputs in the 4 controls.
LQR_NAMES = ("theta", "phi", "q", "p", "u", "v")
LQR_STATES = indices(*LQR_NAMES)
LQR_INPUTS = (CONTROL_NAMES.index("lat"), CONTROL_NAMES.index("lon"))
Q_DEFAULT = (1.0, 1.0, 0.1, 0.1, 1.0, 1.0)
R_DEFAULT = 10.0


def jacobians(heli: Helicopter, state, controls, eps: float = 1e-6):
    """Central-difference Jacobians (12x12, 12x4) of the plant derivative at (state, controls)."""
    x0 = np.asarray(state, dtype=float)
    u0 = np.asarray(controls, dtype=float)
    A = np.zeros((N_STATE, N_STATE))
    B = np.zeros((N_STATE, len(u0)))
    for i in range(N_STATE):
        dx = np.zeros(N_STATE)
        dx[i] = eps
        A[:, i] = (np.array(heli.derivative(x0 + dx, u0)) - np.array(heli.derivative(x0 - dx, u0))) / (2 * eps)
    for j in range(len(u0)):
        du = np.zeros(len(u0))
        du[j] = eps
        B[:, j] = (np.array(heli.derivative(x0, u0 + du)) - np.array(heli.derivative(x0, u0 - du))) / (2 * eps)
    return A, B


@dataclass
class Design:
    """Everything the onboard controller needs from the linear design."""

    dt: float
    trim_state: State
    trim_controls: tuple
    A_full: np.ndarray
    B_full: np.ndarray
    A: np.ndarray  # 6x6, x = [theta phi q p u v]
    B: np.ndarray  # 6x2, u = [lat lon]
    K: np.ndarray  # 2 x (6 + 2 delay) discrete LQR gain on [x, u_{k-delay} .. u_{k-1}], u = -K z
    delay: int  # actuation delay in control ticks the design accounts for
    Q: np.ndarray
    R: np.ndarray

    @property
    def closed_loop_eigs(self) -> np.ndarray:
        """Continuous-equivalent closed-loop eigenvalues log(z)/dt of the discrete loop."""
        Az, Bz = augmented(self.A, self.B, self.dt, self.delay)
        z = np.linalg.eigvals(Az - Bz @ self.K)
        z = z[np.abs(z) > 1e-12]  # pure-delay states sit at the origin
        return np.log(z.astype(complex)) / self.dt


def c2d(A, B, dt: float):
    """Zero-order-hold discretisation: expm of [[A, B], [0, 0]] dt, as python-control's c2d(..., "zoh") computes
    it (scipy.signal.cont2discrete). Plain scipy.linalg: python-control takes over a second to import, on the
    onboard's start-up path (tests/test_onboard.py checks the two agree)."""
    from scipy.linalg import expm

    n, m = B.shape
    em = np.zeros((n + m, n + m))
    em[:n, :n], em[:n, n:] = A, B
    ms = expm(em * dt)[:n, :]
    return ms[:, :n], ms[:, n:]


def dlqr(A, B, Q, R):
    """Discrete LQR gain K (u = -K x) from the stabilising solution of the discrete Riccati equation, the way
    python-control's dlqr does without slycot."""
    from scipy.linalg import solve, solve_discrete_are

    X = solve_discrete_are(A, B, Q, R, s=np.zeros((A.shape[0], B.shape[1])))
    return solve(B.T @ X @ B + R, B.T @ X @ A)


def augmented(A, B, dt: float, delay: int):
    """ZOH discretisation at dt with `delay` ticks of actuation delay as extra states:
    z = [x, u_{k-delay}, ..., u_{k-1}], z+ = Az z + Bz u_k (the oldest command is the one applied)."""
    Ad, Bd = c2d(A, B, dt)
    if delay == 0:
        return Ad, Bd
    n, m = Bd.shape
    N = n + m * delay
    Az = np.zeros((N, N))
    Bz = np.zeros((N, m))
    Az[:n, :n] = Ad
    Az[:n, n:n + m] = Bd
    for i in range(delay - 1):
        Az[n + m * i:n + m * (i + 1), n + m * (i + 1):n + m * (i + 2)] = np.eye(m)
    Bz[n + m * (delay - 1):, :] = np.eye(m)
    return Az, Bz


def design(heli: Helicopter | None = None, dt: float = 0.02, q=Q_DEFAULT, r=R_DEFAULT, delay: int = 0) -> Design:
    heli = heli or Helicopter()
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or np.any(q < 0) or not np.all(np.isfinite(q)):
        raise ValueError(f"LQR Q must be 6 non-negative finite weights, got {q.tolist()}")
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"LQR R must be a positive number, got {r!r}")
    if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay <= 10:
        raise ValueError(f"actuation delay must be 0..10 ticks, got {delay!r}")
    state, controls = heli.trim()
    A_full, B_full = jacobians(heli, state, controls)
    idx = np.array(LQR_STATES)
    A = A_full[np.ix_(idx, idx)]
    B = B_full[np.ix_(idx, np.array(LQR_INPUTS))]
    Q = np.diag(q)
    R = r * np.eye(2)
    K = diskcache.array("lqr", lambda: gain(A, B, dt, delay, Q, R), (A, B, dt, delay, Q, R), code=(__file__,))
    return Design(dt=dt, trim_state=state, trim_controls=controls, A_full=A_full, B_full=B_full, A=A, B=B,
                  K=K, delay=delay, Q=Q, R=R)


def gain(A, B, dt: float, delay: int, Q, R) -> np.ndarray:
    """The discrete LQR gain of `design` (scipy: read from the disk cache after its first computation)."""
    Az, Bz = augmented(A, B, dt, delay)
    Qz = np.zeros((Az.shape[0],) * 2)
    Qz[:6, :6] = Q  # the delayed commands carry no weight of their own
    return np.asarray(dlqr(Az, Bz, Qz, R))


# The derived hover model of docs/model.md §3, for the cross-check.
REFERENCE_A = np.array([
    [0, 0, 1, 0, 0, 0],
    [0, 0, 0, 1, 0, 0],
    [0, 0, -18.58, -1.02, 0, 0],
    [0, 0, 1.99, -36.13, 0, 0],
    [-9.81, 0, 0.889, 0.049, -0.033, 0],
    [0, 9.81, 0.049, -0.889, 0, -0.073],
])
REFERENCE_B = np.array([
    [0, 0], [0, 0], [-24.47, 202.04], [-392.86, -47.58], [1.171, -9.668], [-9.668, -1.171],
])


def main(argv=None) -> int:
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    import sys

    delay = int(sys.argv[1]) if argv is None and len(sys.argv) > 1 else 2
    d = design(delay=delay)
    print("hover trim: state phi=%.5f theta=%.5f rad; controls lat=%.5f lon=%.5f col=%.5f ped=%.5f rad"
          % (d.trim_state.phi, d.trim_state.theta, *d.trim_controls))
    print("\nA (x = [%s])\n%s" % (" ".join(LQR_NAMES), d.A))
    print("\nB (u = [lat lon])\n%s" % d.B)
    print("\neig(A) =", np.sort_complex(np.linalg.eigvals(d.A)))
    print("\nreference A (docs/model.md §3)\n%s\nreference B\n%s" % (REFERENCE_A, REFERENCE_B))
    print("\ndiscrete LQR at %.0f Hz with %d ticks of actuation delay, Q = diag%s, R = %g I"
          % (1 / d.dt, d.delay, tuple(float(v) for v in np.diag(d.Q)), d.R[0, 0]))
    print("K =\n%s" % d.K)
    print("closed-loop eigenvalues (continuous equivalent) =", np.sort_complex(d.closed_loop_eigs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
