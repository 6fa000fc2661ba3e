"""Tests of the RCT compensator core (services/ground/rct.py)."""
import dataclasses
import logging
import math

import numpy as np
import pytest
import torch

from services.ground.rct import RCT, RCTConfig, configure_torch

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

configure_torch()

# A generic path point and errors (m, m/s, m/s²).
XD, VD, AD = [0.3, -0.4], [0.05, 0.08], [-0.01, 0.02]
E, ED = [0.12, -0.07], [0.02, 0.01]


def _randomise(net: RCT, seed=1, scale=0.3):
    """Non-zero output layer so every gradient block is exercised (the init has W2 = 0)."""
    g = torch.Generator().manual_seed(seed)
    sd = net.state_dict()
    net.load_state_dict({k: (torch.rand(v.shape, generator=g, dtype=torch.float64) * 2 - 1) * scale
                         for k, v in sd.items()})


def _g(net: RCT, xd=XD, vd=VD, ad=AD):
    """g = kp C_N + kd Ċ_N per axis, unclamped region assumed."""
    cn, cnd = net.predict(xd, vd, ad)
    return net.config.kp * cn + net.config.kd * cnd


# ---------------------------------------------------------------- (a) gradient


@pytest.mark.parametrize("form", ["decoupled", "coupled"])
@pytest.mark.parametrize("activation", ["tanh", "sigmoid", "relu"])
def test_cn_dot_is_time_derivative_along_path(form, activation):
    net = RCT(RCTConfig(form=form, activation=activation, max_output=100, max_rate=100), seed=3)
    _randomise(net)
    xd, vd, ad = map(np.array, (XD, VD, AD))
    _, cnd = net.predict(xd, vd, ad)
    h = 1e-4
    cp, _ = net.predict(xd + vd * h + 0.5 * ad * h * h, vd + ad * h, ad)
    cm, _ = net.predict(xd - vd * h + 0.5 * ad * h * h, vd - ad * h, ad)
    np.testing.assert_allclose(cnd, (cp - cm) / (2 * h), rtol=1e-5, atol=1e-10)


@pytest.mark.parametrize("form", ["decoupled", "coupled"])
@pytest.mark.parametrize("activation", ["tanh", "sigmoid"])
@pytest.mark.parametrize("normalised", [True, False])
def test_update_follows_minus_grad_of_eq21(form, activation, normalised):
    """Δθ = c · Σ_o v_o ∂(kp C_N + kd Ċ_N)_o/∂θ with c > 0, the Jacobian checked by finite differences."""
    cfg = RCTConfig(form=form, activation=activation, normalised=normalised, lr=1e-3, kp=0.8, kd=1.0,
                    max_output=100, max_rate=100)
    net = RCT(cfg, seed=5)
    _randomise(net)
    sd0 = net.state_dict()
    # Finite-difference Jacobian of g w.r.t. every weight, contracted with v: expected = −∂E/∂θ (eq. 21).
    v = cfg.kp * np.array(E) + cfg.kd * np.array(ED)
    expected = {k: np.zeros(t.shape) for k, t in sd0.items()}
    for name in sd0:
        for idx in np.ndindex(*sd0[name].shape):
            out = []
            for sgn in (+1, -1):
                sd = {k: t.clone() for k, t in sd0.items()}
                sd[name][idx] += sgn * 1e-6
                net.load_state_dict(sd)
                out.append(_g(net))
            expected[name][idx] = v @ (out[0] - out[1]) / 2e-6
    net.load_state_dict(sd0)

    net.step(XD, VD, AD, E, ED)
    sd1 = net.state_dict()
    # Per net (one per axis in the decoupled form): NLMS scales each net's step by its own positive factor.
    for n in range(sd0["W1"].shape[0]):
        dtheta = np.concatenate([(sd1[k] - sd0[k])[n].numpy().ravel() for k in sd0])
        exp_n = np.concatenate([expected[k][n].ravel() for k in sd0])
        assert np.linalg.norm(dtheta) > 0
        factor = dtheta @ exp_n / (exp_n @ exp_n)
        assert factor > 0
        np.testing.assert_allclose(dtheta, factor * exp_n, rtol=1e-5, atol=1e-7 * np.abs(dtheta).max())
    if not normalised:
        assert factor == pytest.approx(cfg.lr, rel=1e-5)
    elif form == "decoupled":
        # NLMS per axis net: the step moves g by exactly lr·v (to first order).
        np.testing.assert_allclose(_g(net) - _g_before(cfg, sd0), cfg.lr * v, rtol=1e-3)


def _g_before(cfg, sd0):
    net = RCT(cfg, seed=5)
    net.load_state_dict(sd0)
    return _g(net)


@pytest.mark.filterwarnings("ignore:.*torch.jit.script.*:DeprecationWarning")  # raised inside torch.func
def test_analytic_jacobian_matches_autograd():
    """Independent reference: a plain torch net, Ċ_N by forward-mode jvp, ∂g/∂θ by reverse mode."""
    cfg = RCTConfig(form="decoupled", lr=1e-3, normalised=False, kp=1.3, kd=0.7, max_output=100, max_rate=100)
    net = RCT(cfg, seed=11)
    _randomise(net, seed=4)
    sd = net.state_dict()
    params = {k: v.clone().requires_grad_(True) for k, v in sd.items()}
    xd, vd, ad = map(lambda a: torch.tensor(a, dtype=torch.float64), (XD, VD, AD))
    x = torch.stack((xd / cfg.pos_scale, vd / cfg.vel_scale), 1)  # (2 axes, 2 inputs)
    xdot = torch.stack((vd / cfg.pos_scale, ad / cfg.vel_scale), 1)

    def net_fn(xx):
        h = torch.tanh(torch.einsum("nhi,ni->nh", params["W1"], xx) + params["b1"])
        return torch.einsum("noh,nh->no", params["W2"], h) + params["b2"]

    y, ydot = torch.func.jvp(net_fn, (x,), (xdot,))
    v = cfg.kp * torch.tensor(E, dtype=torch.float64) + cfg.kd * torch.tensor(ED, dtype=torch.float64)
    # E = ½|v - (kp C_N + kd Ċ_N)|² differentiated at the current point gives −v·∂g/∂θ, eq. (21).
    surrogate = -(v.view(2, 1) * (cfg.kp * y + cfg.kd * ydot)).sum()
    grads = torch.autograd.grad(surrogate, list(params.values()))
    net.step(XD, VD, AD, E, ED)
    sd1 = net.state_dict()
    for (k, g) in zip(params, grads):
        torch.testing.assert_close(sd1[k] - sd[k], -cfg.lr * g, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------- (b) toy closed loop


def _toy_loop(net, steps=4000, dt=0.02, delay=1, kv=2.0, kp=1.0):
    """Two double-integrator axes under an onboard P-position / P-velocity loop (eq. 16 with C_N):
    a = kv (v_d + Ċ_N + kp (x_d + C_N - x) - v) + d(t), d a force disturbance (m/s²) on from t = 0 plus a slow
    sinusoid. Ground sees the fix `delay` ticks late and its (C_N, Ċ_N) arrives `delay` ticks later."""
    w, R = 2 * math.pi / 80.0, 0.75  # circle, 1.5 m diameter

    def path(t):
        c, s = math.cos(w * t), math.sin(w * t)
        return (np.array([R * s, R - R * c]), np.array([R * w * c, R * w * s]),
                np.array([-R * w * w * s, R * w * w * c]))

    p, vel = np.zeros(2), np.zeros(2)
    fixes, comps = [], []
    err, sig = np.zeros(steps), np.zeros(steps)
    for k in range(steps):
        t = k * dt
        xd, vd, ad = path(t)
        fixes.append((t, p.copy(), vel.copy()))
        if net is not None and k >= delay:
            tf, pf, vf = fixes[k - delay]
            xdf, vdf, _ = path(tf)
            comps.append(net.step(xd, vd, ad, xdf - pf, vdf - vf))
            sig[k] = net.training_signal
        else:
            comps.append((np.zeros(2), np.zeros(2)))
        cn, cnd = comps[k - delay] if k >= delay else (np.zeros(2), np.zeros(2))
        d = np.array([0.3, -0.2]) + 0.1 * np.array([math.sin(0.03 * t), math.cos(0.03 * t)])
        acc = kv * (vd + cnd + kp * (xd + cn - p) - vel) + d
        vel = vel + acc * dt
        p = p + vel * dt
        err[k] = np.hypot(*(xd - p))
    return err, sig


@pytest.mark.parametrize("form", ["decoupled", "coupled"])
def test_toy_loop_rct_beats_pd(form):
    steps = 4000  # 80 s at 50 Hz
    err_pd, _ = _toy_loop(None, steps)
    net = RCT(RCTConfig(form=form, lr=0.01), seed=0)
    err_rct, sig = _toy_loop(net, steps)
    tail = slice(steps // 2, None)
    q = steps // 5
    # training signal shrinks over the run (what is left is the lag of an integrator-like learner on a circle)
    assert sig[-q:].mean() < 0.1 * sig[1:q].max()
    assert sig[-q:].mean() < 0.5 * sig[1:q].mean()
    # tracking error much smaller than without the network
    assert err_rct[tail].max() < 0.2 * err_pd[tail].max()
    assert not net.diverged and net.rejected_count == 0


def test_toy_loop_default_lr_survives_one_second_each_way():
    """The default integral gain (lr 0.05 per 0.1 s update = 0.01 per 50 Hz update in this loop), 1 s delay each
    way (50 ticks): stable and still better than PD."""
    steps = 4000
    err_pd, _ = _toy_loop(None, steps)
    net = RCT(RCTConfig(lr=RCTConfig().lr / 5), seed=0)
    err_rct, sig = _toy_loop(net, steps, delay=50)
    tail = slice(steps // 2, None)
    assert err_rct[tail].max() < 0.5 * err_pd[tail].max()
    assert sig[-steps // 5:].mean() < 0.5 * sig[50:steps // 5].mean()


# ---------------------------------------------------------------- (c) determinism


def test_determinism_same_seed_identical_different_seed_differs():
    cfg = RCTConfig()
    a, b, c = RCT(cfg, 7), RCT(cfg, 7), RCT(cfg, 8)
    np.testing.assert_array_equal(a.weights(), b.weights())
    assert not np.array_equal(a.weights(), c.weights())
    rs = np.random.default_rng(0)
    for _ in range(200):
        args = [rs.normal(size=2) * 0.1 for _ in range(5)]
        oa, ob = a.step(*args), b.step(*args)
        np.testing.assert_array_equal(oa[0], ob[0])
        np.testing.assert_array_equal(oa[1], ob[1])
    np.testing.assert_array_equal(a.weights(), b.weights())
    for k in a.state_dict():
        assert torch.equal(a.state_dict()[k], b.state_dict()[k])


def test_outputs_are_float_arrays_of_length_2_and_start_at_zero():
    net = RCT(RCTConfig(), 0)
    cn, cnd = net.predict(XD, VD, AD)
    assert cn.shape == cnd.shape == (2,) and cn.dtype == cnd.dtype == np.float64
    np.testing.assert_array_equal(cn, 0.0)  # output layer starts at zero: no kick at switch-on
    assert net.training_signal == 0.0
    net.step(XD, VD, AD, E, ED)
    assert net.training_signal == pytest.approx(np.hypot(*(np.array(E) + np.array(ED))))


# ---------------------------------------------------------------- (d) guards


@pytest.mark.parametrize("bad", [1e300, float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("where", ["xd", "vd", "ad", "e", "edot"])
def test_bad_inputs_rejected_without_touching_weights(bad, where, caplog):
    net = RCT(RCTConfig(), 0)
    for _ in range(20):
        net.step(XD, VD, AD, E, ED)
    w0 = net.weights()
    good = net.predict(XD, VD, AD)
    args = dict(xd=list(XD), vd=list(VD), ad=list(AD), e=list(E), edot=list(ED))
    args[where][1] = bad
    with caplog.at_level(logging.WARNING, logger="services.ground.rct"):
        cn, cnd = net.step(**args)
    assert np.isfinite(cn).all() and np.isfinite(cnd).all()
    np.testing.assert_array_equal(net.weights(), w0)
    assert net.rejected_count == 1 and not net.diverged
    assert where in net.last_message and "rejected" in net.last_message
    assert any("rejected" in r.getMessage() for r in caplog.records)
    if where in ("e", "edot"):  # path is fine: still predicts there
        np.testing.assert_array_equal(cn, good[0])
    # and it keeps working afterwards
    cn2, _ = net.step(XD, VD, AD, E, ED)
    assert np.isfinite(cn2).all() and net.updates == 21


def test_malformed_input_rejected():
    net = RCT(RCTConfig(), 0)
    cn, cnd = net.step([1.0], VD, AD, E, ED)
    assert net.rejected_count == 1 and "malformed" in net.last_message
    np.testing.assert_array_equal(cn, 0.0)


@pytest.mark.parametrize("form", ["decoupled", "coupled"])
def test_divergent_learning_rate_is_caught_and_latched_to_zero(form, caplog):
    net = RCT(RCTConfig(form=form, lr=1e6, normalised=False), 0)
    outs = []
    with caplog.at_level(logging.ERROR, logger="services.ground.rct"):
        for _ in range(50):
            outs.append(net.step(XD, VD, AD, E, ED))
    assert net.diverged and not net.active and net.divergence_count == 1
    assert "diverged" in net.last_message and "lr=1e+06" in net.last_message
    assert any("diverged" in r.getMessage() for r in caplog.records)
    for cn, cnd in outs:
        assert np.isfinite(cn).all() and np.isfinite(cnd).all()
        assert np.abs(cn).max() <= net.config.max_output
    np.testing.assert_array_equal(outs[-1][0], 0.0)
    np.testing.assert_array_equal(net.predict(XD, VD, AD)[0], 0.0)
    net.reset()
    assert net.active and not net.diverged and np.isfinite(net.weights()).all()


def test_divergence_reinit_mode_keeps_outputs_finite():
    net = RCT(RCTConfig(lr=1e6, normalised=False, on_diverge="reinit"), 0)
    for _ in range(20):
        cn, cnd = net.step(XD, VD, AD, E, ED)
        assert np.isfinite(cn).all() and np.isfinite(cnd).all()
        assert np.abs(cn).max() <= 1.0 and np.abs(cnd).max() <= 0.5
    assert net.divergence_count >= 1 and net.active
    assert np.isfinite(net.weights()).all()


def test_nonfinite_weights_are_detected():
    net = RCT(RCTConfig(), 0)
    sd = net.state_dict()
    sd["W2"][0, 0, 0] = float("nan")
    net.load_state_dict(sd)
    cn, cnd = net.step(XD, VD, AD, E, ED)
    assert net.diverged and "non-finite" in net.last_message
    np.testing.assert_array_equal(cn, 0.0)
    np.testing.assert_array_equal(cnd, 0.0)


def test_output_clamped_with_antiwindup():
    net = RCT(RCTConfig(max_output=0.05, lr=0.05), 0)
    for _ in range(2000):  # persistent error pushes C_N to the clamp
        cn, cnd = net.step(XD, [0, 0], [0, 0], [0.5, -0.5], [0, 0])
    np.testing.assert_allclose(np.abs(cn), 0.05)
    np.testing.assert_array_equal(cnd, 0.0)
    assert not net.diverged  # anti-windup keeps the raw output from running away


def test_update_every():
    net = RCT(RCTConfig(update_every=3), 0)
    for _ in range(7):
        net.step(XD, VD, AD, E, ED)
    assert net.calls == 7 and net.updates == 3  # calls 0, 3, 6


# ---------------------------------------------------------------- (e) forms


@pytest.mark.parametrize("form", ["decoupled", "coupled"])
@pytest.mark.parametrize("activation", ["tanh", "sigmoid", "relu"])
def test_forms_and_activations_run(form, activation):
    net = RCT(RCTConfig(form=form, activation=activation, hidden=4), 2)
    for _ in range(100):
        cn, cnd = net.step(XD, VD, AD, E, ED)
    assert cn.shape == (2,) and np.isfinite(cn).all() and np.abs(cn).max() > 0
    n_in = 2 if form == "decoupled" else 4
    assert net.state_dict()["W1"].shape[-2:] == (4, n_in)


# ---------------------------------------------------------------- (f) config validation


@pytest.mark.parametrize("field, value", [
    ("form", "both"), ("activation", "gelu"), ("on_diverge", "panic"), ("hidden", 0), ("hidden", 2.5),
    ("hidden", True), ("update_every", 0), ("lr", 0.0), ("lr", -1.0), ("lr", float("nan")), ("lr", "0.1"),
    ("normalised", 1), ("eps", 0.0), ("pos_scale", 0.0), ("vel_scale", -0.1), ("kp", 0.0), ("kd", -1.0),
    ("max_output", float("inf")), ("max_rate", 0.0), ("init_scale", -1.0), ("max_input", 0.0),
    ("diverge_factor", 0.5),
])
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=rf"RCTConfig\.{field}\b") as exc:
        RCTConfig(**{field: value})
    assert repr(value) in str(exc.value)


def test_config_defaults_valid_and_frozen():
    cfg = RCTConfig()
    assert (cfg.form, cfg.hidden, cfg.activation, cfg.normalised) == ("decoupled", 10, "tanh", True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lr = 1.0
    RCTConfig(kd=0.0)  # kd = 0 allowed


def test_bad_seed_and_config_rejected():
    with pytest.raises(ValueError):
        RCT(RCTConfig(), -1)
    with pytest.raises(ValueError):
        RCT({"lr": 1}, 0)
