"""The ILC ground (services/ground/ilc.py): its convergence condition refuses a gain beyond it at start, naming
the option and the margin, and a field stiffer than the condition allows; it learns only from fixes flown with
its compensation (a counterfactual); its learnt map survives a checkpoint; it cuts the error of a repeated path
pass by pass; against a force that does not repeat it hands over to rct-da; the mesh: tests/test_ilc_mesh.py."""
import math

import numpy as np
import pytest

from services.clock import to_ns
from services.compose import make_ground
from services.ground import checkpoint
from services.inprocess import run as run_inprocess
from services.messages import Gps
from services.options import OptionError, build

PERIOD = 10.0  # s: a short lap, so that a few of them fly quickly
WIND = "tests.helpers.wind_plugin:PathWind"
TREE = {"scenario": "circle", "controller": "ilc", "circle": {"period": PERIOD}, "disturbance_model": WIND,
        "plugin": {"disturbance": {"period": PERIOD}}, "ilc": {"settle_s": 1.0, "blend_s": 2.0, "q_sigma": 0.2}}
# q_sigma 0.2 s: a 10 s lap meets the stand-in's 1 m waves at about 3 rad/s, which the default's band leaves out


def test_a_gain_beyond_the_convergence_condition_is_refused_naming_it_and_the_margin():
    with pytest.raises(OptionError) as err:
        build({**TREE, "ilc": {"gain": 2.1}})
    text = str(err.value)
    assert text.startswith("ilc.gain = 2.1") and "margin -" in text and "\n" not in text
    ground = make_ground(build(TREE))  # the default is inside it, with its margin
    assert 0 < ground.rct.condition < 1
    with pytest.raises(OptionError) as err:  # the same gain, for a field stiffer than it can learn through
        build({**TREE, "ilc": {**TREE["ilc"], "stiffness": 2.2}})
    assert str(err.value).startswith("ilc.gain = 0.8") and "stiffness 2.2" in str(err.value)


@pytest.fixture(scope="module")
def laps():
    """Six laps of the wind-field circle, 1 s each way: the summary and the series."""
    return run_inprocess(build({**TREE, "duration": 6 * PERIOD, "link": {"delay": 1.0}}))


def test_the_error_falls_pass_by_pass_and_the_margin_is_reported(laps):
    summary, series = laps
    ilc = summary["rct"]["ilc"]
    assert ilc["margin"] > 0 and not ilc["frozen"]
    t = series["t"]
    err = np.hypot(series["x_d"] - series["x"], series["y_d"] - series["y"])
    lap = [np.max(err[(t >= j * PERIOD) & (t < (j + 1) * PERIOD)]) for j in range(6)]
    assert lap[5] < 0.25 * lap[0], lap  # 64 cm to 14 (12 with the law before the measured local gain); no learning: 64
    assert all(b <= a * 1.05 for a, b in zip(lap[2:], lap[3:])), lap
    m = np.asarray(ilc["map"]["m"])
    assert m.shape == (100, 2) and np.max(np.abs(m)) > 0.01  # the learnt disturbance, in the log


def _fixes(n: int, comp_from: int, comp_to: int, comp: float, offset: float, ground=None, first: int = 0):
    """A steady stream of fixes on the circle with a 2 cm error; those in [comp_from, comp_to) flown with `comp`
    and `offset` (m) more error. To a new ground, or to `ground` from fix `first` on (10 a second)."""
    ground = ground or make_ground(build(TREE))
    path = ground.path
    ref = None
    for i in range(first, first + n):
        k = 5 * i
        t = k * 0.02
        (x, y, _), (vx, vy, _), _ = path.sample(t)
        bad = comp_from <= i < comp_to
        extra = offset if bad else 0.0
        stamp = -1 if ref is None else ref.stamp_ns  # it flies the last path sample, received at once
        fix = Gps(stamp_ns=to_ns(t), seq=i, x=x + 0.02 * math.sin(0.7 * t) + extra, y=y, z=0.0, vx=vx, vy=vy,
                  vz=0.0, cn_x=ref.cn_x if ref else 0.0, cn_y=ref.cn_y if ref else 0.0, comp=comp if bad else 1.0,
                  ref_stamp_ns=stamp, rx_ref_stamp_ns=stamp, rx_ref_ns=to_ns(t) if ref else -1)
        ground.on_gps(fix, to_ns(t))
        ref = ground.tick(k)
    return ground.rct


def test_it_learns_only_from_fixes_flown_with_its_compensation():
    """Fixes flown in the failsafe (comp < 1) carry a large error: the maps are as if it were not there; the same
    error flown with comp = 1 changes them (the test can fail)."""
    n, a, b = 450, 400, 440  # 4.5 laps, the odd fixes in the last (the map keeps the latest pass)
    clean = _fixes(n, a, b, 0.5, 0.0)
    failsafe = _fixes(n, a, b, 0.5, 0.5)
    flown = _fixes(n, a, b, 1.0, 0.5)
    assert np.max(np.abs(clean.K)) > 1e-3 and np.max(np.abs(clean.M)) > 1e-3
    for name in ("M", "K", "E", "C", "gb"):
        assert np.array_equal(getattr(clean, name), getattr(failsafe, name)), name
    assert not np.array_equal(clean.M, flown.M) and not np.array_equal(clean.K, flown.K)



def test_a_fix_that_came_after_a_fresher_one_is_learnt_from_too():
    """The ground core flies on the freshest fix of each sample period; with jitter one in seven comes late or
    two in one period. K learns from every fix: here fix 30 comes after 31, and both bins get their error
    (before, 30's bin had none)."""
    ground = make_ground(build(TREE))
    ilc = _fixes(30, 0, 0, 1.0, 0.0, ground=ground)
    ground.tick(150)  # nothing new at 3.0 s
    stamp = max(ilc._refs)  # the sample flown
    for i in (31, 30):
        t = i * 0.1
        (x, y, _), (vx, vy, _), _ = ground.path.sample(t)
        ground.on_gps(Gps(stamp_ns=to_ns(t), seq=i, x=x + 0.01, y=y, z=0.0, vx=vx, vy=vy, vz=0.0, cn_x=0.0, cn_y=0.0,
                          comp=1.0, ref_stamp_ns=stamp, rx_ref_stamp_ns=stamp, rx_ref_ns=to_ns(3.0)), to_ns(3.1))
    ground.tick(155)
    for t in (3.0, 3.1):
        b = ilc.phase.index(t)
        assert ilc.ts[b] == pytest.approx(t) and ilc.E[b][0] == pytest.approx(-0.01), t


def test_the_learnt_map_survives_a_checkpoint(tmp_path):
    learnt = _fixes(450, 0, 0, 1.0, 0.0)
    ground = make_ground(build(TREE))
    ground.rct = learnt
    checkpoint.save(str(tmp_path), ground, "run")
    new = make_ground(build(TREE))
    assert checkpoint.restore(str(tmp_path), new, "run") == "restored"
    for name in learnt.ARRAYS:
        assert np.array_equal(getattr(new.rct, name), getattr(learnt, name)), name
    assert (new.rct.rho, new.rct._wk, new.rct._wn) == (learnt.rho, learnt._wk, learnt._wn)
    assert checkpoint.restore(str(tmp_path), new, "another run").startswith("rejected: from run")


def test_the_delay_estimate_survives_a_checkpoint_and_a_bad_one_is_rejected(tmp_path):
    """A respawned ilc ground plays its map at the right place from its first fix: the link's delay estimate comes
    back with the map (it took 2-3 s to settle again, the map flown at the wrong place meanwhile)."""
    ground = make_ground(build(TREE))
    est = ground.estimator
    est.x, est.P, est.samples, est._t = np.array([0.02, 1e-6, 1.0, 0.01]), np.diag([1e-4, 1e-12, 1e-4, 1e-5]), 40, 12.5
    checkpoint.save(str(tmp_path), ground, "run")
    new = make_ground(build(TREE))
    assert new.estimator.summary() != est.summary()
    assert checkpoint.restore(str(tmp_path), new, "run") == "restored"
    assert new.estimator.summary() == est.summary() and new.estimator.heli_time(10**10) == est.heli_time(10**10)
    est.x = np.array([math.nan, 0.0, 1.0, 0.0])
    checkpoint.save(str(tmp_path), ground, "run")
    fresh = make_ground(build(TREE))
    assert checkpoint.restore(str(tmp_path), fresh, "run").startswith("rejected: delay estimate")
    assert fresh.estimator.samples == 0


def test_a_force_that_does_not_repeat_hands_over_to_rct_da():
    """The paper's vibration at a frequency that moves by 240 degrees a lap: the repeat test finds it does not
    repeat, K is no longer flown, and from the third lap the error is rct-da's (within 10 %)."""
    tree = {k: v for k, v in TREE.items() if k != "plugin"}
    tree.update(disturbance_model="vibration", disturbance={"freq": 2 * math.pi / 15, "ramp_s": 1.0},
                duration=5 * PERIOD, link={"delay": 1.0})
    ilc, series = run_inprocess(build(tree))
    # ilc's network is rct-da's without its skill gain (ILC.SKILL)
    _, ref = run_inprocess(build({**{k: v for k, v in tree.items() if k != "ilc"}, "controller": "rct-da",
                                  "rct_da": {**tree.get("rct_da", {}), "skill_scale": False}}))
    assert ilc["rct"]["ilc"]["rho"] > 1.1 and ilc["rct"]["ilc"]["repeat_weight"] == 0.0
    late = series["t"] >= 3 * PERIOD
    worst = [np.max(np.abs(s["x_d"][late] - s["x"][late])) for s in (series, ref)]
    assert worst[0] <= 1.1 * worst[1], worst


def test_a_respawned_ground_learns_nothing_in_its_first_lap_and_sees_no_divergence(tmp_path):
    """After a respawn the error is the outage's, not one that repeats: learnt, it spoilt the next lap, and the
    divergence check took the pass for divergence and leaked K. The maps learn again a lap after the respawn."""
    ground = make_ground(build(TREE))
    ground.rct = _fixes(450, 0, 0, 1.0, 0.0)  # 4.5 laps learnt, then killed
    checkpoint.save(str(tmp_path), ground, "run")
    new = make_ground(build(TREE))
    assert checkpoint.restore(str(tmp_path), new, "run") == "restored"
    learnt = new.rct.report()["ilc"]
    _fixes(90, 0, 90, 1.0, 0.2, ground=new, first=460)  # respawned 1 s later, 9 s flown 20 cm off
    assert new.rct.report()["ilc"]["map"] == learnt["map"] and new.rct.report()["ilc"]["events"] == []
    _fixes(30, 0, 30, 1.0, 0.2, ground=new, first=560)  # a lap after the respawn: learnt from again
    assert new.rct.report()["ilc"]["map"]["m"] != learnt["map"]["m"]


def test_a_share_of_the_gain_that_changes_along_the_path_moves_k_smoothly():
    """A bin's share weighs its error before the learning filter: where the share steps from 1 to 0.2, K after
    one update has no jump (scaled after the filter, as last round, K jumped by 0.8 of the step there)."""
    ilc = make_ground(build(TREE)).rct
    n = ilc.phase.n
    ilc.E[:], ilc.ts[:] = 0.01, 0.0  # a 1 cm error at every bin, this pass
    ilc.gb[:] = 1.0
    ilc.gb[n // 2:] = 0.2
    ilc._local_gain = lambda b, fresh, now: None  # the shares as set
    for b in range(n):
        ilc._update_bin(b * ilc.phase.bin_s, 1.0)
    k = ilc.K[:, 0]
    far = abs(k[n // 4] - k[3 * n // 4])  # the steps where the share is 1 and 0.2
    assert far > 0.5 * abs(k[n // 4])
    assert np.max(np.abs(np.diff(k))) < 0.25 * far, (np.max(np.abs(np.diff(k))), far)


def test_the_share_is_the_models_loop_gain_over_the_measured_one():
    """Around a bin the error changed 5 times as much as the compensation flown from the pass before: the loop is
    5 times softer than the model there, and the bin's share is 1/5; where it changed as much, the share is 1."""
    ilc = make_ground(build(TREE)).rct
    n, t = ilc.phase.n, 20.0
    ilc.ts[:], ilc.ts0[:] = t, t - PERIOD
    ilc.C0[:], ilc.C[:] = 0.0, 0.01
    ilc.E0[:], ilc.E[:] = 0.06, 0.01  # 5 cm less error for 1 cm more compensation
    ilc.E[n // 2:] = 0.05  # 1 cm less there
    fresh = np.ones(n, bool)
    ilc._local_gain(10, fresh, t)
    ilc._local_gain(3 * n // 4, fresh, t)
    assert ilc.gb[10] == pytest.approx(0.2) and ilc.gb[3 * n // 4] == pytest.approx(1.0)




# s: down-link outages once K is flown. An outage also loses the samples in flight (1 s of them here), so the first
# loses 2.5 s of samples, less than the lead; the second is a dead link.
SHORT, DEAD = (16.0, 17.5), (24.0, 40.0)
ALONE = {**TREE, "ilc": {**TREE["ilc"], "net_weight": 0.0}, "link": {"delay": 1.0}}  # K alone: its lead from the start


@pytest.fixture(scope="module")
def outages():
    """K flown alone at 1 s each way: with the down link cut twice (30 s), and without (the first 20 s)."""
    cut = run_inprocess(build({**ALONE, "duration": 30.0, "link": {"delay": 1.0, "down": {"outages": [SHORT, DEAD]}}}))
    return cut, run_inprocess(build({**ALONE, "duration": 20.0}))


def test_a_loss_shorter_than_the_preview_lead_is_flown_through_on_the_buffered_map(outages):
    """K is known a lap ahead, so it is sent preview_lead (3 s) ahead: the onboard's buffer holds the next 3 s.
    Losing 2.5 s of samples, it flies on exactly as without the loss until the samples in hand run out (they are
    for up to 3 s after the last one arrived), then on the last one's rates across the play times lost, and the
    failsafe, the only thing that fades K out, stays quiet. Sent only the playout delay ahead, the failsafe
    tripped 0.5 s into the outage and faded K out."""
    (summary, series), (ref_summary, ref) = outages
    assert ref_summary["rct"]["ilc"]["preview_lead_s"] == 3.0  # (the cut flight's starts again after the failsafe)
    assert not [f for f in summary["faults"] if f["source"] == "down link" and f["t"] < DEAD[0]]
    t = ref["t"]
    held = (t >= SHORT[0] - 1.0) & (t < SHORT[0] + 2.9)
    assert np.max(np.hypot(ref["cn_x"], ref["cn_y"])[held]) > 0.01  # K is flown there (up to 2 cm)
    for name in ("x", "y", "cn_x", "cn_y"):
        assert np.max(np.abs(series[name][:len(t)][held] - ref[name][held])) <= 1e-9, name


def test_a_dead_link_trips_the_failsafe_once_the_buffered_preview_runs_out(outages):
    """The buffer is no excuse for a dead link: the failsafe trips the link timeout (0.5 s) after the play time of
    the last sample in, i.e. 3.5 s into the outage (the samples in flight lost, the playout delay's margin gained),
    where it tripped 0.5 s into it without the lead."""
    summary, _ = outages[0]
    trips = [f["t"] for f in summary["faults"] if f["source"] == "down link" and f["what"].startswith("silent")]
    assert len(trips) == 1, summary["faults"]
    assert 3.3 <= trips[0] - DEAD[0] <= 3.7, trips


GRADIENT = {**TREE, "ilc": {**TREE["ilc"], "gradient": True}}
S_TRUE = np.array([[1.5, -0.5], [0.3, 2.0]])  # m/s^2 per m: a field's gradient, as stiff as the loop in places


def _compliance(ilc, signal):
    """signal (n, 2) through the loop's compliance G_F, circular over the pass, from the loop model's response at
    every frequency of the pass (not ILC's cut taps)."""
    n, m = ilc.phase.n, ilc.model
    w = 2 * np.pi * np.arange(n // 2 + 1) / ilc.period
    out = np.empty_like(signal)
    for a in (0, 1):
        g = [np.linalg.solve(np.exp(1j * x * m.dt) * np.eye(len(m.z)) - m.Phi, m._force[:, a])[6 + a] for x in w]
        out[:, a] = np.fft.irfft(np.fft.rfft(signal[:, a]) * np.array(g), n=n)
    return out


def _two_passes(ilc, s):
    """The pass before and this one at every bin, the error differing by a smooth wave that turns (both axes),
    the rebuilt disturbance moved by it through the gradient s as the loop would: dd = G_F (s de)."""
    n, t = ilc.phase.n, 20.0
    ph = 2 * np.pi * np.arange(n) / n
    de = 0.05 * np.column_stack([np.sin(ph) + 0.5 * np.cos(3 * ph), np.cos(2 * ph) - 0.4 * np.sin(ph)])
    ilc.ts[:], ilc.ts0[:] = t, t - ilc.period
    ilc.E0[:], ilc.E[:] = 0.02, 0.02 + de
    ilc.D0[:], ilc.D[:] = 0.1, 0.1 + _compliance(ilc, de @ s.T)
    return np.ones(n, bool), t


def test_the_fields_gradient_is_estimated_from_how_the_disturbance_moved_with_the_error():
    """Two passes whose errors differ, and whose rebuilt disturbance differs as a field with gradient S_TRUE moves
    it through the loop: each bin's estimate is S_TRUE (the error's own level and the disturbance on the path, the
    same in both passes, tell nothing). A disturbance that did not move with the error gives no gradient."""
    for s in (S_TRUE, np.zeros((2, 2))):
        ilc = make_ground(build(GRADIENT)).rct
        fresh, t = _two_passes(ilc, s)
        for b in range(0, ilc.phase.n, 7):
            ilc._gradient(b, fresh, t)
            assert np.allclose(ilc.S[b], s, atol=0.05), (b, ilc.S[b])


def test_with_the_gradient_the_learning_inverts_the_loop_the_field_makes():
    """The loop from C to the error with the field's gradient S is (1 - G_F S)^-1 G. With S known, one update's
    step (before the gain and Q) is G's inverse of (1 - G_F S) e: flown, it would move the error by e. The step
    without the gradient is G's inverse of e alone, 1 / (1 - G_F S) times too large where S pushes away."""
    ilc = make_ground(build(GRADIENT)).rct
    n = ilc.phase.n
    ilc.S[:] = S_TRUE
    ph = 2 * np.pi * np.arange(n) / n
    ilc.E[:] = 0.03 * np.column_stack([np.sin(ph), np.cos(ph)])
    fresh = np.ones(n, bool)
    half = (len(ilc.taps) - 1) // 2
    want = ilc.E - _compliance(ilc, ilc.E @ S_TRUE.T)
    for b in (0, 30, 61):
        got = ilc._through_gradient(b, half, fresh)[half]
        assert np.allclose(got, want[b], atol=2e-4), (b, got, want[b])
    assert np.max(np.abs(want - ilc.E)) > 0.01  # the gradient moves it by more than a centimetre


def test_after_a_dead_link_longer_than_the_lead_the_new_samples_are_flown_at_once():
    """The down link dead for 8 s, more than the lead holds: the failsafe trips. Once it is back, the samples sent
    the lead ahead would be due 3 s later, and the onboard would fly its last old sample extrapolated along a line
    until then (2.0 m off this circle; 1.4 m after a respawn that took 8 s at 1x). A fix flown in the failsafe
    starts the lead again from 0, so the error after the link is back is within that before the cut."""
    summary, series = run_inprocess(build({**ALONE, "duration": 30.0,
                                           "link": {"delay": 1.0, "down": {"outages": [(16.0, 24.0)]}}}))
    assert [f["what"].split(":")[0] for f in summary["faults"]][:1] == ["silent for 0.52 s"]
    t, err = series["t"], np.hypot(series["x_d"] - series["x"], series["y_d"] - series["y"])
    before, after = (np.max(err[(t >= a) & (t < b)]) for a, b in ((10.0, 16.0), (24.0, 30.0)))
    assert after <= before, (before, after)  # 12.8 against 19.4 cm; with the lead kept, 203 cm
