"""Nonlinear 6-DOF X-Cell model: rigid body eqs. (1)-(2), main rotor (3)-(6), quasi-steady flapping (7)-(8).

The state and the controls, their order and units, are defined once in services/state.py (State, Controls).

Conventions and choices (docs/model.md §8 has the long form):
- Flapping follows the paper's (Padfield's) convention: a1 > 0 tilts the disc forward, b1 > 0 to the left, so
  X_mr = T a1 and Y_mr = -T b1. The paper's moments (5)-(6) come from Gavrilets, whose a1, b1 have the opposite
  sign; taken literally they make the rate damping positive (docs/model.md §2). We use L = -(K_beta + T h) b1,
  M = -(K_beta + T h) a1, which gives a stable flapping-damped body.
- With eq. (8) as printed, positive lon tilts the disc aft: forward stick is NEGATIVE lon.
- The 16/gamma terms of (7)-(8) use the flybar Lock number (docs/model.md §2).
- The rotational equations are Euler's (I_xx p' = (I_yy - I_zz) q r + L, ...); the paper prints the inertia
  differences with the opposite sign, which only matters at large rates.
- Thrust: blade-element C_T = (a sigma / 4)(2/3 theta0 - lambda) with the inflow frozen at its hover value and
  shifted by the heave velocity, lambda = (V_i - w)/(Omega R): cheap and gives heave damping. Same for the tail
  rotor. Rotor speed is constant, so the engine torque Q_e equals the main rotor torque.
- Fuselage drag (3)-(4) in the rotor downwash, V_inf = |(u, v, w - V_i)|; no Z_fus, as in the paper's (1).
"""
from __future__ import annotations

import math

import numpy as np

from services.state import CONTROL_NAMES, State

from .params import XCellParams


class Helicopter:
    """The plant: `derivative` for analysis, `step` for simulation (fixed-step RK4)."""

    def __init__(self, params: XCellParams | None = None, dt: float = 0.01):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 0.05):
            raise ValueError(f"plant step dt must be in (0, 0.05] s, got {dt!r}")
        self.params = params or XCellParams()
        self.dt = float(dt)
        self.constants = constants(self.params)
        k = self.constants
        self._deriv = lambda s, c, d: deriv(s, c, d, k)
        P = self.params
        self.limits = (P.lat_max, P.lon_max, P.col_max, P.ped_max)

    def derivative(self, state, controls, dist=(0.0, 0.0, 0.0)):
        """State derivative (tuple of 12) for a state, controls (lat, lon, col, ped) and a world-frame
        disturbance acceleration (m/s^2). Controls are used as given (no saturation): that is `step`'s job."""
        return self._deriv(state, controls, dist)

    def saturate(self, controls):
        """Clip controls to the actuator limits; reject non-finite values with a message naming the input."""
        out = []
        for name, value, limit in zip(CONTROL_NAMES, controls, self.limits):
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"command {name} must be finite, got {value}")
            out.append(-limit if value < -limit else limit if value > limit else value)
        return out

    def step(self, state, controls, dist=(0.0, 0.0, 0.0), n: int = 1):
        """Advance `n` RK4 steps of `dt` with saturated controls and the disturbance held over the interval."""
        u = self.saturate(controls)
        f, c = deriv, self.constants  # not self._deriv: one call fewer per stage
        h = self.dt
        h2 = 0.5 * h
        h6 = h / 6.0
        s = list(state)
        for _ in range(n):
            k1 = f(s, u, dist, c)
            k2 = f([a + h2 * b for a, b in zip(s, k1)], u, dist, c)
            k3 = f([a + h2 * b for a, b in zip(s, k2)], u, dist, c)
            k4 = f([a + h * b for a, b in zip(s, k3)], u, dist, c)
            s = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        return State._make(s)

    def trim(self, psi: float = 0.0):
        """Hover trim at rest: returns (State, controls) with every acceleration zero (to ~1e-12)."""

        def residual(z):
            col, lat, lon, ped, phi, theta = z
            state = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, phi, theta, psi, 0.0, 0.0, 0.0]
            d = self._deriv(state, (lat, lon, col, ped), (0.0, 0.0, 0.0))
            return [d[3], d[4], d[5], d[9], d[10], d[11]]

        z, res = _newton(residual, [0.1, 0.0, 0.0, 0.1, 0.0, 0.0])
        if res > 1e-9:
            raise ValueError(f"the parameters cannot hover: trim residual {res:.3g} (thrust or tail rotor "
                             "authority too small for m, g, limits)")
        col, lat, lon, ped, phi, theta = (float(v) for v in z)
        controls = (lat, lon, col, ped)
        for name, value, limit in zip(CONTROL_NAMES, controls, self.limits):
            if abs(value) > limit:
                raise ValueError(f"hover needs {name} = {value:.4f} rad, beyond its limit {limit}: "
                                 "so the parameters cannot hover")
        return State(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, phi, theta, psi, 0.0, 0.0, 0.0), controls


def _newton(f, z0, iters: int = 30, eps: float = 1e-7):
    """Newton's method with a forward-difference Jacobian: returns (z, max |f(z)|). Six unknowns and a smooth
    residual need nothing more (and scipy.optimize would cost every service a third of a second to import)."""
    z = np.array(z0, dtype=float)
    r = np.array(f(z))
    for _ in range(iters):
        if np.max(np.abs(r)) < 1e-13:
            break
        J = np.empty((len(r), len(z)))
        for j in range(len(z)):
            dz = np.zeros(len(z))
            dz[j] = eps
            J[:, j] = (np.array(f(z + dz)) - r) / eps
        try:
            z = z - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            break
        r = np.array(f(z))
        if not np.all(np.isfinite(r)):
            break
    res = float(np.max(np.abs(r))) if np.all(np.isfinite(r)) else float("inf")
    return z, res


def world_velocity(state):
    """World-frame (NED) velocity of a state."""
    _, _, _, u, v, w, phi, theta, psi = state[:9]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        ct * cp * u + (sf * st * cp - cf * sp) * v + (cf * st * cp + sf * sp) * w,
        ct * sp * u + (sf * st * sp + cf * cp) * v + (cf * st * sp - sf * cp) * w,
        -st * u + sf * ct * v + cf * ct * w,
    )


def constants(P: XCellParams) -> tuple:
    """The plain floats `deriv` reads, in its order, derived once from the parameters."""
    omega, S_b = P.omega_mr, P.S_beta
    sixteen_g = 16.0 / P.gamma_fb
    flap_k = 1.0 / (1.0 + S_b * S_b)
    p_on_b = (S_b + sixteen_g) * flap_k / omega  # d b1 / d p  (= d a1 / d q)
    q_on_b = -(S_b * sixteen_g - 1.0) * flap_k / omega  # d b1 / d q  (= -d a1 / d p)
    rho, sigma, tip = P.rho, P.solidity, P.tip_speed
    thrust_k = rho * P.disc_area * tip * tip  # T = thrust_k * C_T
    torque_k = thrust_k * P.R_mr
    cq_profile = sigma * P.C_D0 / 8.0
    # Tail rotor: inflow frozen at the hover value that balances the main rotor torque.
    A_tr = math.pi * P.R_tr**2
    tip_tr = P.omega_mr * P.gear_tr * P.R_tr
    lam0 = P.v_induced_hover / tip
    ct_hover = P.m * P.g / thrust_k
    q_hover = torque_k * (ct_hover * lam0 + cq_profile)
    v_i_tr = math.sqrt((q_hover / P.l_tr) / (2.0 * rho * A_tr))
    half_rho = 0.5 * rho
    return (P.m, P.g, P.Ixx, P.Iyy, P.Izz, P.h_mr, P.K_beta, S_b, flap_k, p_on_b, q_on_b, tip, thrust_k,
            P.a_mr * sigma / 4.0, P.C_T_max, P.v_induced_hover, torque_k, cq_profile, rho * A_tr * tip_tr * tip_tr,
            P.a_tr * (P.n_blades * P.c_tr / (math.pi * P.R_tr)) / 4.0, tip_tr, v_i_tr, P.l_tr, P.h_tr,
            half_rho * P.S_x, half_rho * P.S_y, half_rho * P.S_vf, P.a_vf, half_rho * P.S_ht, P.a_ht, P.l_ht)


def deriv(s, c, d, k):
    """The state derivative: state s, controls c, world disturbance d, constants k (`constants`). The simulator's
    hot path, in plain Python that numba also compiles (services/plant/kernel.py): keep it to scalar arithmetic
    and the math module, in this order of operations, so both give the same bits."""
    (m, g, Ixx, Iyy, Izz, h_mr, K_beta, S_b, flap_k, p_on_b, q_on_b, tip, thrust_k, ct_k, ct_max, v_i, torque_k,
     cq_profile, thrust_tr_k, ct_tr_k, tip_tr, v_i_tr, l_tr, h_tr, fus_x, fus_y, vf_k, vf_a, ht_k, ht_a, l_ht) = k
    _, _, _, u, v, w, phi, theta, psi, p, q, r = s
    lat, lon, col, ped = c
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)

    # Main rotor thrust and torque.
    lam = (v_i - w) / tip
    c_t = ct_k * (2.0 / 3.0 * col - lam)
    c_t = ct_max if c_t > ct_max else -ct_max if c_t < -ct_max else c_t
    T = thrust_k * c_t
    Q_e = torque_k * (c_t * lam + cq_profile)

    # Quasi-steady flapping, eqs. (7)-(8), p_bar = p / Omega.
    b1 = flap_k * (S_b * lon + lat) + p_on_b * p + q_on_b * q
    a1 = flap_k * (S_b * lat - lon) - q_on_b * p + p_on_b * q
    Kh = K_beta + T * h_mr
    X_mr, Y_mr, Z_mr = T * a1, -T * b1, -T
    L_mr, M_mr = -Kh * b1, -Kh * a1

    # Fuselage drag in the downwash, eqs. (3)-(4).
    wd = w - v_i
    V_inf = math.sqrt(u * u + v * v + wd * wd)
    X_fus = -fus_x * u * V_inf
    Y_fus = -fus_y * v * V_inf

    # Tail rotor (thrust to the left, pushing the nose right) and vertical fin, both at the tail.
    v_tail = v - l_tr * r + h_tr * p
    T_tr = thrust_tr_k * ct_tr_k * (2.0 / 3.0 * ped - (v_i_tr - v_tail) / tip_tr)
    Y_tr = -T_tr
    Y_vf = -vf_k * (vf_a * abs(u) * v_tail + abs(v_tail) * v_tail)
    L_tr, N_tr = h_tr * Y_tr, -l_tr * Y_tr
    L_vf, N_vf = h_tr * Y_vf, -l_tr * Y_vf

    # Horizontal stabiliser.
    w_ht = w + l_ht * q
    Z_ht = -ht_k * (ht_a * abs(u) * w_ht + abs(w_ht) * w_ht)
    M_ht = l_ht * Z_ht

    # World-frame disturbance acceleration into body axes (R^T d).
    dN, dE, dD = d
    r11, r12, r13 = ct * cp, ct * sp, -st
    r21, r22, r23 = sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct
    r31, r32, r33 = cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct
    ax = r11 * dN + r12 * dE + r13 * dD
    ay = r21 * dN + r22 * dE + r23 * dD
    az = r31 * dN + r32 * dE + r33 * dD

    # Eq. (1).
    du = v * r - w * q - g * st + (X_mr + X_fus) / m + ax
    dv = w * p - u * r + g * sf * ct + (Y_mr + Y_fus + Y_tr + Y_vf) / m + ay
    dw = u * q - v * p + g * cf * ct + (Z_mr + Z_ht) / m + az
    dp = (q * r * (Iyy - Izz) + L_mr + L_vf + L_tr) / Ixx
    dq = (p * r * (Izz - Ixx) + M_mr + M_ht) / Iyy
    dr = (p * q * (Ixx - Iyy) - Q_e + N_vf + N_tr) / Izz

    # Eq. (2) and position kinematics (body velocity rotated to the world).
    tt = st / ct
    dphi = p + (q * sf + r * cf) * tt
    dtheta = q * cf - r * sf
    dpsi = (q * sf + r * cf) / ct
    dx = r11 * u + r21 * v + r31 * w
    dy = r12 * u + r22 * v + r32 * w
    dz = r13 * u + r23 * v + r33 * w
    return (dx, dy, dz, du, dv, dw, dphi, dtheta, dpsi, dp, dq, dr)


def as_array(state) -> np.ndarray:
    return np.asarray(state, dtype=float)
