"""Faults in sim clock: the onboard failsafe, no wind-up at the ground, outages that are deterministic and equal
on the mesh and in process (docs/faults.md)."""
import os

import numpy as np
import pytest

from services.inprocess import run as run_inprocess
from services.mesh_run import run_mesh
from services.onboard.failsafe import Failsafe
from services.options import build

PD_BAND_CM = (20.0, 15.0)  # x, y: what PD alone achieves on the circle, with margin (issue 8)
OUTAGES = {"down": {"outages": [[100.0, 160.0]]}, "up": {"outages": [[250.0, 300.0]]}}


def _run(tree):
    return run_inprocess(build({"scenario": "circle", "controller": "rct", **tree}))


def _max_cm(series, t0=0.0, t1=np.inf):
    t = series["t"]
    m = (t >= t0) & (t < t1)
    return (100 * np.max(np.abs(series["x_d"][m] - series["x"][m])),
            100 * np.max(np.abs(series["y_d"][m] - series["y"][m])))


def test_failsafe_judges_arrival_gaps_not_age():
    fs = Failsafe(0.02, link_timeout=0.5, fallback_tau=2.0)
    ws = []
    for k in range(1000):  # every 5th tick a message, whatever its age: a steady delay is healthy
        if k >= 50 and k % 5 == 0:
            fs.arrived(k)
        ws.append(fs.update(k))
    assert ws == [1.0] * 1000 and not fs.events


def test_failsafe_fades_out_and_back_without_a_step():
    fs = Failsafe(0.02, link_timeout=0.5, fallback_tau=2.0)
    ws = []
    for k in range(3000):
        if k % 5 == 0 and not 500 <= k < 1500:  # 20 s of silence from t = 10 s
            fs.arrived(k)
        ws.append(fs.update(k))
    ws = np.array(ws)
    assert ws[:520].min() == 1.0  # the timeout, 0.5 s after the last arrival
    assert ws[1400] == 0.0  # mission on PD
    assert ws[-1] == 1.0 and ws[1500:1599].max() < 1.0  # ramped back in over fallback_tau
    assert np.max(np.abs(np.diff(ws))) < 0.02  # smooth: at most 1.5 x 1/100 per tick for tau = 2 s
    assert [e.what.split(":")[0] for e in fs.events] == ["silent for 0.52 s", "back after 20.10 s",
                                                         "compensation restored"]


def test_fault_free_results_are_the_papers(reference):
    summary, _ = reference({"scenario": "circle", "controller": "rct"})  # also test_rct_system's
    assert summary["faults"] == []
    assert summary["error_cm"]["x"]["max"] == pytest.approx(2.00, abs=0.01)
    assert summary["error_cm"]["y"]["max"] == pytest.approx(0.91, abs=0.01)


@pytest.fixture(scope="module")
def outage_run():
    return _run({"link": OUTAGES})


def test_outages_stay_in_the_pd_band_and_leave_no_wind_up(outage_run):
    summary, series = outage_run
    assert all(m <= b for m, b in zip(_max_cm(series), PD_BAND_CM))
    assert all(m <= 3.0 for m in _max_cm(series, 160.0 + 30.0, 250.0))  # 30 s after the down-link outage
    assert all(m <= 3.0 for m in _max_cm(series, 300.0 + 30.0))  # 30 s after the up-link outage
    assert np.max(np.abs(series["cn_x"])) < 0.5 and np.max(np.abs(series["cn_y"])) < 0.5  # far from the 1 m clamp
    sources = [(f["source"], f["what"].split(" ")[0]) for f in summary["faults"]]
    assert sources == [("down link", "silent"), ("down link", "back"), ("down link", "compensation"),
                       ("up link", "silent"), ("up link", "back")]
    assert 100.4 <= summary["faults"][0]["t"] <= 100.6 and 250.5 <= summary["faults"][3]["t"] <= 250.7


def test_without_the_echo_the_network_winds_up(outage_run, monkeypatch):
    """Counterfactual: fixes that hide the failsafe (comp always 1) let the ground learn from PD's errors during
    the down-link outage, and the compensation it returns with is far off."""
    import msgspec

    from services.onboard.core import OnboardCore

    tick = OnboardCore.tick

    def tick_hiding_the_failsafe(self, k, pose):
        cmd, gps = tick(self, k, pose)
        return cmd, (msgspec.structs.replace(gps, comp=1.0) if gps is not None else None)

    monkeypatch.setattr(OnboardCore, "tick", tick_hiding_the_failsafe)
    _, series = _run({"link": OUTAGES, "duration": 250.0})  # flown up to the end of the window judged
    assert series["t"][-1] >= 250.0 - 0.03
    assert max(_max_cm(series, 160.0, 250.0)) > 2 * max(_max_cm(outage_run[1], 160.0, 250.0))


def test_outages_are_deterministic_and_the_mesh_flies_them_the_same(outage_run, tmp_path):
    # Both outages, every fault and 30 s of recovery after the last: a run cut there is the full run's start.
    summary, series = outage_run
    cut = {"link": OUTAGES, "duration": 330.0}
    again, series2 = _run(cut)
    n = len(series2["x"])
    assert series["t"][n - 1] < 330.0 <= series["t"][n] and summary["faults"][-1]["t"] < 330.0 - 29.0
    assert again["faults"] == summary["faults"] and np.array_equal(series["x"][:n], series2["x"])
    mesh_summary, mesh_series = run_mesh(build({"scenario": "circle", "controller": "rct", "mode": "mesh",
                                                **cut, "logger": False}), str(tmp_path), quiet=True)
    assert mesh_summary["faults"] == summary["faults"]
    for name in ("x", "y", "cn_x", "cn_y"):
        assert np.max(np.abs(mesh_series[name] - series[name][:n])) <= 1e-9


def test_the_fault_figure_comes_from_the_log_alone(tmp_path):
    from services.analysis.faults import fault_events, faults_figure
    from services.analysis.synth import record_run

    opts = build({"scenario": "circle", "controller": "rct", "duration": 40.0,
                  "link": {"down": {"outages": [[10.0, 20.0]]}}})
    log = str(tmp_path / "run.mcap")
    summary, series = record_run(opts, log)
    events = fault_events(log)
    assert [(e["source"], round(e["t"], 2)) for e in events] == [(f["source"], f["t"]) for f in summary["faults"]]
    assert (tmp_path / "out").exists() is False
    png = faults_figure(log, str(tmp_path / "out"))
    assert os.path.getsize(png) > 10_000
