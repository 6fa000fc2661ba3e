"""Issue 17, the runtime half (docs/reliability.md): nothing outside the flight holds the aircraft, a stale path
sample is never flown, a respawned ground does not wait for the observers, and a watchdog says when the aircraft
missed its deadlines. The `wall` tests fly at 1x (three flights, about 70 s together); the others are instant."""
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from services import graph, messages
from services.clock import to_ns
from services.inprocess import run as run_inprocess
from services.logger.losses import Gaps
from services.logger.reader import iter_records, read_metadata
from services.messages import Ref
from services.mesh_run import MAX_RESPAWNS
from services.options import OptionError, build
from services.rejects import Rejections

sys.path.insert(0, os.path.dirname(__file__))
from helpers.hang import fly, in_sequence, kill_every_life, signal_service, stop_for  # noqa: E402
from test_wall import PD_BAND_CM, tolerance_ok  # noqa: E402

HERE = os.path.dirname(__file__)
HOLD_S = 15.0  # how long each victim is stopped
PLAYOUT_S = 0.5  # OnboardCore.HOLD_S: a sample older than the link's usual age by more is stale


def observer(out, fixes):
    """An outsider with the viewer's credentials, subscribed to everything of the run (tests/helpers/observer.py)."""
    with open(f"{fixes}.err", "w") as err:
        return subprocess.Popen([sys.executable, os.path.join(HERE, "helpers", "observer.py"), str(out),
                                 "--fixes", str(fixes)], stderr=err)


def fixes_of(path) -> np.ndarray:
    """The onboard's fixes the observer saw: (stamp, echoed path stamp, comp) rows."""
    with open(path) as f:
        return np.array([json.loads(line) for line in f if line.strip()], dtype=float)


def misses(summary, name):
    return summary["services"][name]["deadline_misses"]


# --- the hung logger and the hung observer ---------------------------------------------------------------------
HUNG_S = 24.0


@pytest.fixture(scope="module")
def hung_observers(tmp_path_factory):
    out = tmp_path_factory.mktemp("hung") / "run"
    os.makedirs(out)
    peer = observer(out, out.parent / "fixes.jsonl")
    try:
        stop_peer = in_sequence((0.0, lambda: os.kill(peer.pid, signal.SIGSTOP)),
                                (HOLD_S, lambda: os.kill(peer.pid, signal.SIGCONT)))
        code, err, summary, ran = fly(out, ["--controller", "rct"], HUNG_S,
                                      [(2.0, stop_for(out, "logger", HOLD_S)), (2.0, stop_peer)])
    finally:
        os.kill(peer.pid, signal.SIGCONT)
        peer.terminate()
        peer.wait(10)
    ref, _ = run_inprocess(build({"scenario": "circle", "controller": "rct", "duration": HUNG_S}))
    return out, code, err, summary, ran, ref, fixes_of(out.parent / "fixes.jsonl")


@pytest.mark.wall
@pytest.mark.xdist_group("hung_observers")  # one flight: both on one worker
def test_a_hung_logger_and_observer_do_not_hold_the_aircraft(hung_observers):
    out, code, err, summary, ran, ref, fixes = hung_observers
    assert code == 0 and summary["status"] == "completed", err[-3000:]
    assert len(ran) == 2  # both were stopped, for 15 s
    n = round(HUNG_S / 0.02)
    assert misses(summary, "plant") <= n / 1000 and misses(summary, "onboard") <= n / 1000, (
        {k: (v.get("deadline_misses"), v.get("priority")) for k, v in summary["services"].items()},
        summary["faults"])
    # As an outsider with observer credentials, the stopped peer changed the flight by no more than 1x does.
    assert tolerance_ok(summary["error_cm"], ref["error_cm"]), (summary["error_cm"], ref["error_cm"])
    t = fixes[:, 0] * 1e-9
    assert t.min() < 2.0 and t.max() > HUNG_S - 1.0  # it saw the run before and after its stop


@pytest.mark.wall
@pytest.mark.xdist_group("hung_observers")  # one flight: both on one worker
def test_the_logger_that_fell_behind_counts_its_losses_and_marks_its_segment(hung_observers):
    out, code, err, summary, ran, ref, fixes = hung_observers
    report = summary["services"]["logger"]
    pose = messages.key(summary["run_id"], graph.POSE)
    assert report["complete"] is False and report["lost"][pose] > 100
    assert report["recorded"][pose] + report["lost"][pose] == round(HUNG_S / 0.02)  # every pose accounted for
    segment = read_metadata(out / "run.mcap")["segment"]
    assert segment["complete"] == "false" and json.loads(segment["lost"]) == report["lost"]
    assert any(f["source"] == "logger" and "segment run.mcap incomplete" in f["what"] for f in summary["faults"])


# --- the hung ground, then the logger gone for good, then the ground killed -----------------------------------
GROUND_S = 32.0
RESUMED = 2.0 + HOLD_S  # the ground's SIGCONT, at the earliest


@pytest.fixture(scope="module")
def hung_ground(tmp_path_factory):
    out = tmp_path_factory.mktemp("ground") / "run"
    steps = in_sequence((0.0, lambda: signal_service(out, "ground", signal.SIGSTOP)),
                        (HOLD_S, lambda: signal_service(out, "ground", signal.SIGCONT)),
                        # after the backlog (the first segment holds what the onboard flew): the logger and each
                        # of its respawns killed as it comes, until they are used up
                        (1.5, kill_every_life(out, "logger", 1 + MAX_RESPAWNS)),
                        (0.5, lambda: signal_service(out, "ground", signal.SIGKILL)))
    code, err, summary, ran = fly(out, ["--controller", "rct"], GROUND_S, [(2.0, steps)])
    return out, code, err, summary, ran


def fixes_logged(out) -> np.ndarray:
    """The onboard's fixes in the first log segment (cut by the logger's kill): (stamp, echoed path stamp) rows."""
    from services.logger.tools import recover

    fixed = out.parent / "fixed.mcap"
    recover(str(out / "run.mcap"), str(fixed), out=open(os.devnull, "w"))
    rows = [(fix.stamp_ns, fix.ref_stamp_ns) for topic, _, _, _, data in iter_records(str(fixed))
            if topic.endswith("/" + graph.GPS_SENT) for fix in [messages.decode("gps", data)]]
    return np.array(rows, dtype=float)


@pytest.mark.wall
@pytest.mark.xdist_group("hung_ground")  # one flight: both on one worker
def test_a_hung_ground_leaves_the_aircraft_in_the_failsafe_band_and_no_stale_sample_is_flown(hung_ground):
    out, code, err, summary, ran = hung_ground
    assert summary is not None and summary["status"] == "completed, service lost", err[-3000:]
    e = summary["error_cm"]
    assert e["x"]["max"] <= PD_BAND_CM[0] and e["y"]["max"] <= PD_BAND_CM[1]
    assert any(f["source"] == "down link" and "failsafe" in f["what"] for f in summary["faults"])
    assert summary["services"]["onboard"]["stale_refs"] > 0  # the resumed ground's backlog, dropped
    fixes = fixes_logged(out)
    t, flown = fixes[:, 0], fixes[:, 1]
    assert t.max() >= to_ns(RESUMED + 0.5)  # the log covers the backlog's arrival
    assert np.all(np.diff(flown) >= 0)  # the applied path stamps never go backwards
    new = np.flatnonzero(np.diff(flown) > 0) + 1  # each fix that flew a newer sample than the one before
    assert np.any(t[new] > to_ns(RESUMED))  # the ground's samples are flown again after its hang
    assert np.max(t[new] - flown[new]) <= to_ns(PLAYOUT_S + 0.1)  # never older than the playout allows


@pytest.mark.wall
@pytest.mark.xdist_group("hung_ground")  # one flight: both on one worker
def test_the_ground_rejoins_within_its_back_off_with_the_logger_gone(hung_ground):
    out, code, err, summary, ran = hung_ground
    from services.mesh_run import BACKOFF_S

    assert summary["respawns"] == {"logger": 3, "ground": 1}, summary["faults"]
    faults = summary["faults"]
    gone = next(f["t"] for f in faults if f["source"] == "logger" and "after 3 respawns" in f["what"])
    killed = next(f["t"] for f in faults if f["source"] == "ground" and "SIGKILL" in f["what"])
    back = next(f["t"] for f in faults if f["source"] == "ground" and f["what"].startswith("respawned"))
    assert gone < killed < back <= killed + BACKOFF_S[0] + 8.0  # its start-up, not the 30 s barrier timeout
    assert "no ready from" not in (out / "ground.err.log").read_text()


# --- the watchdog ----------------------------------------------------------------------------------------------
@pytest.mark.wall
def test_a_deadline_miss_storm_is_not_completed_and_names_its_cause(tmp_path):
    out = tmp_path / "storm"
    code, err, summary, ran = fly(out, ["--controller", "pd", "--no-logger"], 6.0,
                                  [(2.0, stop_for(out, "plant", 1.0))])
    assert len(ran) == 1 and summary["status"] == "out of limits", err[-3000:]
    assert code != 0
    trips = [f for f in summary["faults"] if f["source"] == "plant" and f["what"].startswith("watchdog: ")]
    assert len(trips) == 1 and "deadline misses" in trips[0]["what"], summary["faults"]
    assert misses(summary, "plant") >= 40  # the second it was stopped, in 20 ms ticks
    assert f"plant: {trips[0]['what']}" in summary["watchdog"]  # the onboard may trip too: its poses came late
    assert "plant: watchdog: " in err  # the launcher's line


# --- the pure parts --------------------------------------------------------------------------------------------
def _ref(stamp_s, seq):
    return Ref(stamp_ns=to_ns(stamp_s), seq=seq, x_d=stamp_s, y_d=0.0, z_d=-1.0, vx_d=0.0, vy_d=0.0)


def test_a_resumed_grounds_backlog_is_dropped_as_stale_but_a_steady_delay_is_not():
    from services.compose import make_onboard

    core = make_onboard(build({"scenario": "circle"}))
    dt = core.dt
    for i in range(50):  # one sample every 0.1 s, each 1 s old on arrival: a steady delay
        core.on_ref(_ref(0.1 * i, i), round((0.1 * i + 1.0) / dt))
    assert core.stale == 0 and core.refs_used == 50
    k = round(21.04 / dt)  # the ground hung from 4.9 s, sent its backlog at once at 20.04 s, 1 s on the link
    for i in range(50, 201):
        core.on_ref(_ref(0.1 * i, i), k)
    assert core.stale == 151 - 5  # flown: only 19.6 .. 20.0 s, at most the hold older than the usual 1 s
    assert core.received.x_d == pytest.approx(20.0)
    core.on_ref(_ref(20.1, 201), round(21.1 / dt))  # and the steady delay after it is fresh again
    assert core.stale == 146 and core.received.x_d == pytest.approx(20.1)


def test_logger_gaps_count_what_fell_behind_and_refuse_a_forged_jump():
    rejected = Rejections("logger")
    gaps = Gaps("r/", 1000, rejected)
    for seq in [0, 1, 2, 7, 8, 10]:
        gaps.see("r/" + graph.POSE, seq)
    for seq in [0, 1, 5, 0, 1, 2]:  # a respawned service's statuses start again at 0
        gaps.see("r/" + graph.ctl("ground"), seq)
    gaps.see("r/" + graph.CMD, 0)
    gaps.see("r/" + graph.CMD, 10**9)  # on an open mesh, anyone could claim that
    gaps.see("r/" + graph.REF, 40)  # a link's delivered side: its own losses are the link's, not counted
    assert gaps.lost == {"r/" + graph.POSE: 5, "r/" + graph.ctl("ground"): 3}
    assert rejected.counts["r/" + graph.CMD] == {"seq jump": 1}
    announced = {"r/" + graph.POSE: 14, "r/" + graph.CMD: 5, "r/" + graph.GPS_SENT: 9, "r/x": 2}
    assert gaps.missing(announced) == {"r/" + graph.POSE: 8, "r/" + graph.CMD: 4, "r/" + graph.ctl("ground"): 3}


def test_a_respawned_loggers_segment_lacks_nothing_it_could_have_had():
    gaps = Gaps("r/", 1000, Rejections("logger"))
    for seq in range(500, 1000):  # it joined at pose 500; the earlier ones are in the segment before
        gaps.see("r/" + graph.POSE, seq)
    assert gaps.missing({"r/" + graph.POSE: 1000}) == {}


@pytest.mark.parametrize("name, value", [("misses_per_1000", 0), ("max_error_m", "3"), ("max_tilt_rad", -1.0)])
def test_a_bad_watchdog_option_fails_at_start_naming_the_field(name, value):
    with pytest.raises(OptionError, match=f"watchdog: {name}"):
        build({"scenario": "circle", "watchdog": {name: value}})
