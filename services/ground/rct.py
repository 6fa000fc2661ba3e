"""Reference compensation technique (RCT): the ground station's on-line neural compensator (Eom & Jung 2005, §4).

The onboard controller applies eq. (16) per horizontal axis, u = kp (e + C_N) + kd (ė + Ċ_N), i.e. it flies the
reference x_d + C_N with velocity reference v_d + Ċ_N. The network, fed with the (normalised) desired path, learns
on-line to minimise E = ½ vᵀv with the training signal v = kp e + kd ė (eq. 17, m/s), by the gradient of eq. (21),

    ∂E/∂w = −v (kp ∂C_N/∂w + kd ∂Ċ_N/∂w)         (the paper prints kp twice; the second is kd)

where Ċ_N = (∂C_N/∂input)·(d input/dt) is the derivative of the output along the path (d input/dt from v_d, a_d).
Forward pass, path derivative and weight gradient are written analytically (no autograd on the hot path: ~4x faster),
in torch and, for a process that compiles its kernels (services/jit.py), as one numba kernel (rct_kernel.py).

What the network really does (docs/model.md §7): its inputs barely change along a slow path, so it cannot store a
time-varying disturbance as a function of them; the on-line update acts as adaptive integral action on v. With the
NLMS step, g = kp C_N + kd Ċ_N moves by exactly lr·v per update (decoupled form), i.e. an integral gain of
lr/(dt·update_every) per second.

Pure core: no I/O, no clock, no global RNG. Call `configure_torch()` once at service start-up.
"""
from __future__ import annotations

import logging
import math

import numpy as np
import torch

from services import jit
from services.seeding import rng

from . import rct_kernel

log = logging.getLogger(__name__)

from services.ground.rct_config import ACTIVATIONS, FORMS, ON_DIVERGE, RCTConfig  # noqa: F401 (re-exported)
_DT = torch.float64


def configure_torch() -> None:
    """Use one intra-op thread. For nets this small the thread hand-off costs more than the maths, and a single
    thread keeps reductions in a fixed order, so runs are bitwise reproducible. The ground service calls this once
    at start-up (it is process-wide)."""
    torch.set_num_threads(1)


class RCT:
    """On-line RCT compensator for the two horizontal axes. Deterministic given (config, seed); float64, CPU.

    Nets are stored batched: N nets with I inputs, H hidden units, O outputs (decoupled: N=2, I=2, O=1; coupled:
    N=1, I=4, O=2). All weights live in one (N, P) tensor so one finiteness check and one add cover them.
    """

    def __init__(self, config: RCTConfig, seed: int):
        if not isinstance(config, RCTConfig):
            raise ValueError(f"config must be an RCTConfig, got {type(config).__name__}")
        self.config = c = config
        self.seed = seed
        # Own stream per the project's seeding convention, turned into a torch.Generator (no global RNG).
        torch_seed = int(rng(seed, "ground/rct").integers(0, 2**63 - 1))
        self._gen = torch.Generator().manual_seed(torch_seed)

        decoupled = c.form == "decoupled"
        N, I, O, H = (2, 2, 1, c.hidden) if decoupled else (1, 4, 2, c.hidden)
        self._dims = (N, I, O, H)
        # Biases are folded in as an extra input fixed at 1 (derivative 0), so one matmul per layer and the bias
        # gradients come out of the same outer products. Layout per net: [W1|b1] (H, I+1), then [W2|b2] (O, H+1).
        nA = H * (I + 1)
        self._theta = torch.zeros(N, nA + O * (H + 1), dtype=_DT)
        self._A1 = self._theta[:, :nA].view(N, H, I + 1)
        self._A2 = self._theta[:, nA:].view(N, O, H + 1)
        assert self._A1.data_ptr() == self._theta.data_ptr()  # views, not copies

        # raw = [xd(2), vd(2), ad(2), e(2), edot(2), 1, 0]; X2[n, i] = [net input i, its time derivative].
        ps, vs = 1.0 / c.pos_scale, 1.0 / c.vel_scale
        if decoupled:  # net n sees axis n: [xd_n/ps, vd_n/vs], derivative [vd_n/ps, ad_n/vs]
            idx = [[[0, 2], [2, 4], [10, 11]], [[1, 3], [3, 5], [10, 11]]]
            scl = [[[ps, ps], [vs, vs], [1, 1]]] * 2
        else:  # one net: [xd_x, xd_y]/ps, [vd_x, vd_y]/vs
            idx = [[[0, 2], [1, 3], [2, 4], [3, 5], [10, 11]]]
            scl = [[[ps, ps], [ps, ps], [vs, vs], [vs, vs], [1, 1]]]
        self._idx = np.array(idx)
        self._scl = np.array(scl, dtype=np.float64)
        self._eyeO = torch.eye(O, dtype=_DT).view(1, O, O, 1)
        self._kpkd = torch.tensor([c.kp, c.kd], dtype=_DT)
        self._W2v = self._A2[..., :H]
        self._HH = torch.zeros(N, H + 1, 2, dtype=_DT)
        self._HH[:, H, 0] = 1.0
        self._h, self._hd = self._HH[:, :H, 0], self._HH[:, :H, 1]
        self._onesH = torch.ones(N, H, dtype=_DT)
        self._K = torch.zeros(N, H, 2, dtype=_DT)
        self._K0, self._K1 = self._K[..., 0], self._K[..., 1]
        # Compiled (services/jit.py): the kernel works on the weights' own memory, in place.
        self._kernel = rct_kernel.Kernel(self._theta.numpy(), self._dims, c) if jit.enabled() else None
        self._lim_out = c.diverge_factor * c.max_output
        self._lim_rate = c.diverge_factor * c.max_rate

        self.calls = 0
        self.updates = 0
        self.divergence_count = 0
        self.rejected_count = 0
        self.last_message: str | None = None
        self._diverged = False
        self._latched_off = False
        self._last_v = np.zeros(2)
        self._last_out = (np.zeros(2), np.zeros(2))
        self._init_weights()

    # ---------------------------------------------------------------- public API

    def step(self, xd, vd, ad, e, edot) -> tuple[np.ndarray, np.ndarray]:
        """One ground tick: learn from the latest errors, then return (C_N, Ċ_N) at the current path point.

        xd, vd, ad: desired position (m), velocity (m/s), acceleration (m/s²) of the path now, [x, y].
        e = x_d - x, edot = v_d - v from the latest fix (the caller compares the fix with the path at the fix's stamp).
        Returns two float64 arrays of length 2 (clamped to max_output / max_rate; never NaN).

        The gradient is taken at the current path point, not at the fix's: the inputs move slowly, and the caller
        keeps one path lookup. Guards: bad inputs -> `rejected_count`, weights untouched (see `_reject`);
        non-finite weights or exploding outputs -> `diverged`, zeros, then per `on_diverge`.
        """
        c = self.config
        k = self.calls
        self.calls += 1
        raw = np.empty(12)
        raw[10:] = 1.0, 0.0
        try:
            if not len(xd) == len(vd) == len(ad) == len(e) == len(edot) == 2:  # no silent broadcasting
                raise ValueError("every argument must have length 2")
            raw[0:2], raw[2:4], raw[4:6], raw[6:8], raw[8:10] = xd, vd, ad, e, edot
        except (ValueError, TypeError) as exc:
            return self._reject(f"malformed input ({exc})", path_ok=False)
        bad = ~(np.abs(raw[:10]) <= c.max_input)  # catches nan too
        if bad.any():
            names = ("xd", "xd", "vd", "vd", "ad", "ad", "e", "e", "edot", "edot")
            which = sorted({names[i] for i in np.flatnonzero(bad)})
            return self._reject(f"non-finite or out-of-range input {which}: {raw[:10][bad].tolist()}",
                                path_ok=not bad[:6].any(), raw=raw)
        if self._latched_off:
            return np.zeros(2), np.zeros(2)

        v = c.kp * raw[6:8] + c.kd * raw[8:10]
        self._last_v = v
        X2 = raw[self._idx] * self._scl
        learn = k % c.update_every == 0
        if self._kernel is not None:
            Y, finite = self._kernel.step(X2, v, learn)
            if learn:
                self.updates += 1
        else:
            X2 = torch.from_numpy(X2)
            fw = self._forward_torch(X2)
            if learn:
                self._update_torch(X2, fw, v)
                fw = self._forward_torch(X2)
            Y = fw[-1].numpy()
            finite = not learn or math.isfinite(self._theta.sum().item())  # nan/inf propagate through the sum
        if not finite:
            return self._diverge("non-finite weights after update")
        return self._output(Y)

    def predict(self, xd, vd, ad) -> tuple[np.ndarray, np.ndarray]:
        """(C_N, Ċ_N) at a path point without learning (e.g. ticks with no new fix). Same clamps as `step`."""
        raw = np.zeros(12)
        raw[10] = 1.0
        try:
            if not len(xd) == len(vd) == len(ad) == 2:
                raise ValueError("every argument must have length 2")
            raw[0:2], raw[2:4], raw[4:6] = xd, vd, ad
        except (ValueError, TypeError) as exc:
            return self._reject(f"malformed input ({exc})", path_ok=False)
        if not (np.abs(raw[:6]) <= self.config.max_input).all():
            return self._reject(f"non-finite or out-of-range path input: {raw[:6].tolist()}", path_ok=False)
        if self._latched_off:
            return np.zeros(2), np.zeros(2)
        X2 = raw[self._idx] * self._scl
        if self._kernel is not None:
            return self._output(self._kernel.forward(X2))
        return self._output(self._forward_torch(torch.from_numpy(X2))[-1].numpy())

    def leak(self, factor: float) -> None:
        """Scale the output layer by `factor` in [0, 1]: C_N and its rate shrink by exactly that factor."""
        self._A2.mul_(factor)

    def reset(self) -> None:
        """Re-draw the weights (continuing the seeded stream) and re-enable learning. Counters are kept."""
        self._init_weights()
        self._diverged = False
        self._latched_off = False
        self._last_out = (np.zeros(2), np.zeros(2))

    @property
    def training_signal(self) -> float:
        """|v| (Euclidean, m/s) of the last accepted step; 0 before the first."""
        return float(np.hypot(*self._last_v))

    @property
    def last_v(self) -> np.ndarray:
        return self._last_v.copy()

    @property
    def diverged(self) -> bool:
        """True once a divergence happened (sticky until `reset()`)."""
        return self._diverged

    @property
    def active(self) -> bool:
        """False while latched off after a divergence (on_diverge="zero")."""
        return not self._latched_off

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of the weights: W1 (N,H,I), b1 (N,H), W2 (N,O,H), b2 (N,O)."""
        A1, A2 = self._A1, self._A2
        return {"W1": A1[..., :-1].clone(), "b1": A1[..., -1].clone(), "W2": A2[..., :-1].clone(),
                "b2": A2[..., -1].clone()}

    def load_state_dict(self, sd: dict) -> None:
        A1, A2 = self._A1, self._A2
        for name, dst in (("W1", A1[..., :-1]), ("b1", A1[..., -1]), ("W2", A2[..., :-1]), ("b2", A2[..., -1])):
            dst.copy_(torch.as_tensor(sd[name], dtype=_DT))

    def weights(self) -> np.ndarray:
        """All weights as one flat float64 array (copy)."""
        return self._theta.numpy().ravel().copy()

    # ---------------------------------------------------------------- internals

    def _init_weights(self) -> None:
        N, I, O, H = self._dims
        s, g = self.config.init_scale, self._gen
        self._A1[..., :-1].copy_((torch.rand(N, H, I, generator=g, dtype=_DT) * 2 - 1) * (s / math.sqrt(I)))
        self._A1[..., -1].copy_((torch.rand(N, H, generator=g, dtype=_DT) * 2 - 1) * s)
        self._A2.zero_()

    def _forward_torch(self, X2):
        """X2 (N, I+1, 2) = [input, d input/dt]. Returns what the update needs and Y (N, O, 2) = [C_N, Ċ_N].
        Writes into persistent buffers (fewer allocations: per-op overhead dominates at this size)."""
        Z = torch.bmm(self._A1, X2)  # (N,H,2): [z, ż = W1 ẋ]
        z, s = Z[..., 0], Z[..., 1]
        h = self._h
        a = self.config.activation
        if a == "tanh":
            torch.tanh(z, out=h)
            d1 = torch.addcmul(self._onesH, h, h, value=-1.0)
        elif a == "sigmoid":
            torch.sigmoid(z, out=h)
            d1 = torch.addcmul(h, h, h, value=-1.0)
        else:
            torch.clamp(z, min=0.0, out=h)
            d1 = (z > 0).to(_DT)
        torch.mul(d1, s, out=self._hd)  # ḣ = σ'(z) ż
        Y = torch.bmm(self._A2, self._HH)  # HH = [[h, ḣ], [1, 0]]: last row feeds b2
        return h, d1, s, Y

    def _update_torch(self, X2, fw, v: np.ndarray) -> None:
        c = self.config
        N, I, O, H = self._dims
        h, d1, s, Y = fw
        # Anti-windup: an output sitting at its clamp is not pushed further out (an update moves it along v).
        y = Y[..., 0].reshape(2).numpy()
        wind = (np.abs(y) >= c.max_output) & (v * y > 0)
        if wind.any():
            v = np.where(wind, 0.0, v)
        # J[n, o, :] = ∂g_o/∂θ_n with g = kp C_N + kd Ċ_N, analytically. Per hidden unit, ∂g/∂z = W2 (kp σ' + kd σ'' ż)
        # and ∂g/∂ż = W2 kd σ'; K holds those two factors without W2, so ∂g/∂[W1|b1] = W2 ⊗ (K @ X2ᵀ).
        K0 = self._K0
        a = c.activation
        if a == "tanh":  # σ'' = −2 h σ'
            torch.mul(h, s, out=K0).mul_(-2.0 * c.kd).add_(c.kp).mul_(d1)
        elif a == "sigmoid":  # σ'' = (1 − 2h) σ'
            torch.mul(h, -2.0, out=K0).add_(1.0).mul_(s).mul_(c.kd).add_(c.kp).mul_(d1)
        else:  # σ'' = 0
            torch.mul(d1, c.kp, out=K0)
        torch.mul(d1, c.kd, out=self._K1)
        M = torch.bmm(self._K, X2.transpose(1, 2))  # (N,H,I+1)
        JA1 = self._W2v.unsqueeze(3) * M.unsqueeze(1)  # (N,O,H,I+1)
        r = torch.matmul(self._HH, self._kpkd)  # (N,H+1): ∂g/∂[W2|b2] = kp h + kd ḣ (and kp for b2)
        JA2 = r.view(N, 1, H + 1) if O == 1 else (self._eyeO * r.view(N, 1, 1, H + 1)).reshape(N, O, O * (H + 1))
        J = torch.cat((JA1.reshape(N, O, H * (I + 1)), JA2), 2)
        vv = v.reshape(N, O)
        if c.normalised:  # NLMS: per net, divide by eps + ||J||_F²
            vv = vv * (c.lr / (c.eps + J.square().sum((1, 2)).numpy()))[:, None]
        else:
            vv = vv * c.lr
        self._theta.add_(torch.bmm(torch.from_numpy(vv).view(N, 1, O), J).view(N, -1))  # −lr ∂E/∂θ (eq. 21)
        self.updates += 1

    def _output(self, Y):
        c = self.config
        out = Y.reshape(2, 2)  # rows = axes x, y; cols = C_N, Ċ_N
        y, yd = out[:, 0], out[:, 1]
        if not (np.isfinite(out).all() and (np.abs(y) <= self._lim_out).all()
                and (np.abs(yd) <= self._lim_rate).all()):
            return self._diverge(f"output exploded or non-finite (C_N={y.tolist()}, dC_N={yd.tolist()})")
        m, mr = c.max_output, c.max_rate
        cn = np.minimum(np.maximum(y, -m), m)
        cnd = np.where(np.abs(y) >= m, 0.0, np.minimum(np.maximum(yd, -mr), mr))
        self._last_out = (cn, cnd)
        return cn.copy(), cnd.copy()

    def _diverge(self, why: str):
        c = self.config
        self._diverged = True
        self.divergence_count += 1
        action = ("compensation latched to zero until reset()" if c.on_diverge == "zero"
                  else "weights re-initialised, compensation zero this tick")
        self.last_message = (f"RCT diverged (event {self.divergence_count}, call {self.calls - 1}): {why}; "
                             f"lr={c.lr:g} normalised={c.normalised}; {action}")
        if self.divergence_count <= 10 or self.divergence_count % 1000 == 0:  # rate-limited: may repeat at 50 Hz
            log.error(self.last_message)
        if c.on_diverge == "zero":
            self._latched_off = True
        else:
            self._init_weights()
        self._last_out = (np.zeros(2), np.zeros(2))
        return np.zeros(2), np.zeros(2)

    def _reject(self, why: str, path_ok: bool, raw=None):
        """Bad inputs never touch the weights. Bad e/ė only: skip learning but still predict at the (good) path.
        Bad path: hold the last returned output (zeros if none) to avoid a jump in the reference."""
        self.rejected_count += 1
        self.last_message = f"RCT rejected input (count {self.rejected_count}, call {self.calls - 1}): {why}"
        if self.rejected_count <= 10 or self.rejected_count % 1000 == 0:
            log.warning(self.last_message)
        if path_ok and raw is not None:
            return self.predict(raw[0:2], raw[2:4], raw[4:6])
        return self._last_out[0].copy(), self._last_out[1].copy()
