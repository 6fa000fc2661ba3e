"""The benchmark (services/benchmark): --quick flies its dozen cells and the tuning on dask; the tuned gain is the
tuning's best and is flown; a leaderboard row reproduces from its printed command to 1e-9 m; the error per lap;
--resume; a part not built yet is skipped with a message; bad specs fail in one line naming the key."""
import json
import os
import shlex
import subprocess
import sys
import textwrap

import pandas as pd
import pytest

from services.benchmark import SpecError, load, parse
from services.benchmark.__main__ import main as bench_main
from services.benchmark.tables import worse_than_pd

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METRICS = ("error_x_rms", "error_x_max", "error_y_rms", "error_y_max")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("bench") / "out")
    assert bench_main(["--quick", "-o", out, "--workers", "2", "--quiet"]) == 0
    return out, pd.read_parquet(os.path.join(out, "results.parquet"))


def test_quick_flies_every_cell_and_the_tuning(quick):
    out, df = quick
    bench = df[df.phase == "bench"]
    assert len(bench) == 12 and len(df[df.phase == "tune"]) == 4 and (df.status == "ok").all()
    assert set(bench.method) == {"pd", "rct", "rct-da"} and set(bench.path) == {"step", "laps"}
    board = open(os.path.join(out, "leaderboard.md")).read()
    for section in ("## step / vibration / clean link / ideal sensors",
                    "## laps / vibration / clean link / ideal sensors", "## Tuned gains",
                    "## Error per lap: laps / vibration / clean link / ideal sensors", "## Where rct-da is worse than PD"):
        assert section in board
    for name in ("error_vs_delay_clean_ideal.png", "laps_laps_vibration_clean_ideal.png"):
        assert os.path.getsize(os.path.join(out, name)) > 1000


def test_the_tuned_gain_is_the_tunings_best_and_is_flown(quick):
    _, df = quick
    tune = df[df.phase == "tune"].copy()
    tune["worst"] = tune[["error_x_max", "error_y_max"]].max(axis=1)
    for delay, g in tune.groupby("delay"):
        best = float(g.loc[g.worst.idxmin(), "gain"])
        flown = df[(df.phase == "bench") & (df.method == "rct") & (df.delay == delay)]
        assert len(flown) == 2 and (flown.gain == best).all()
        assert all(f"--set rct.lr={best!r}" in c for c in flown.command)
    assert df[(df.phase == "bench") & (df.method != "rct")].gain.isna().all()


def test_a_leaderboard_row_reproduces_from_its_command(quick, tmp_path):
    out, df = quick
    board = open(os.path.join(out, "leaderboard.md")).read()
    line = next(ln for ln in board.splitlines() if ln.startswith("- 1 s, rct (seed 1"))
    cmd = line.split("`")[1]
    row = df[df.command == cmd].iloc[0]
    assert (row.path, row.method, row.delay) == ("step", "rct", 1.0)
    args = shlex.split(cmd)[1:] + ["--out", str(tmp_path / "run")]
    subprocess.run([sys.executable, *args], cwd=tmp_path, env={**os.environ, "PYTHONPATH": ROOT}, check=True,
                   stdout=subprocess.DEVNULL)
    e = json.load(open(tmp_path / "run" / "summary.json"))["error_cm"]
    got = (e["x"]["rms"], e["x"]["max"], e["y"]["rms"], e["y"]["max"])
    assert got == pytest.approx(tuple(row[m] for m in METRICS), abs=1e-7)  # cm: 1e-9 m
    assert f"| 1 s | rct | {row.gain:g} | {row.error_x_rms:.2f} | " in board


def test_the_error_per_lap(quick):
    _, df = quick
    laps = df[(df.phase == "bench") & (df.path == "laps")]
    for _, r in laps.iterrows():
        assert len(r.lap_x_max) == len(r.lap_y_rms) == 3  # 60 s of a 20 s circle
        assert max(r.lap_x_max) == pytest.approx(r.error_x_max, abs=1e-12)
        assert max(r.lap_y_max) == pytest.approx(r.error_y_max, abs=1e-12)
    assert all(len(x) == 0 for x in df[df.path == "step"].lap_x_max)  # a path without a period has no laps
    da = laps[(laps.method == "rct-da") & (laps.delay == 0.0)].iloc[0]
    assert da.lap_x_max[2] < da.lap_x_max[0]  # it learns: the last lap is better than the first


def test_resume_flies_nothing_again(quick, capfd):
    out, df = quick
    assert bench_main(["--quick", "-o", out, "--resume", "--quiet", "--no-figures"]) == 0
    err = capfd.readouterr().err
    assert "benchmark tune: 4 runs, 4 already done, 0 to run" in err
    assert "benchmark bench: 12 runs, 12 already done, 0 to run" in err
    again = pd.read_parquet(os.path.join(out, "results.parquet"))
    assert list(again.point) == list(df.point) and list(again.error_x_max) == list(df.error_x_max)


def spec(tmp_path, text):
    p = tmp_path / "spec.toml"
    p.write_text(textwrap.dedent(text))
    return str(p)


def test_a_pending_part_is_skipped_with_its_message_and_an_unknown_one_fails(tmp_path):
    b = load(spec(tmp_path, """
        [methods]
        pd = {controller = "pd"}
        later = {controller = "not-yet", pending = "the later baseline (issue 99)"}
        """), quick=True)
    assert list(b.methods) == ["pd"]
    assert b.skipped == ["methods.later: skipped, the later baseline (issue 99) is not on this branch yet"]
    with pytest.raises(SpecError, match=r"^methods\.typo: controller: unknown 'not-yet'"):
        load(spec(tmp_path, '[methods]\ntypo = {controller = "not-yet"}\n'), quick=True)


@pytest.mark.parametrize("text, message", [
    ('[disturbances]\ngale = {disturbance_model = "gale"}', r"^disturbances\.gale: disturbance_model: unknown 'gale'"),
    ('[methods]\nrct = {controller = "rct", tune = {key = "rct.lr", values = [-0.1]}}',
     r"^methods\.rct\.tune\.values: a gain must be a non-negative number, got -0\.1"),
    ("delays = [-1.0]", r"^delays: must be a list of one-way delays"),
    ("colour = 1", r"^unknown key\(s\) colour"),
    ('[links]\nslow = {"link.delay" = 1.0}', r"^links\.slow\.link\.delay: set by the benchmark"),
    ('[methods]\nrct = {controller = "rct", tune = {key = "rct.lrr", values = [0.1]}}',
     r"^cell \(method = 'rct', .*seed 0\): rct: unknown key\(s\) lrr"),
    ('[tuning]\npath = "spiral"\ndisturbance = "vibration"\nlink = "clean"\nsensing = "ideal"\nseed = 0',
     r"^tuning\.path: 'spiral' is not one of the declared paths"),
])
def test_bad_spec_names_the_key(tmp_path, text, message):
    import re

    from services.benchmark import check, tuning_points

    with pytest.raises(SpecError) as exc:
        check(tuning_points(load(spec(tmp_path, text), quick=True)))
    assert re.search(message, str(exc.value)) and "\n" not in str(exc.value)


def test_bad_input_on_the_command_line_is_one_line_and_exit_2(tmp_path, capfd):
    path = spec(tmp_path, '[methods]\nfoo = {controller = "foo"}\n')
    assert bench_main([path, "--quick", "-o", str(tmp_path / "o")]) == 2
    err = capfd.readouterr().err.strip()
    assert err.startswith(f"error: {path}: methods.foo: controller: unknown 'foo'") and "\n" not in err
    assert bench_main(["--quick", "-o", str(tmp_path / "o"), "--only", "methods=lqr"]) == 2
    assert capfd.readouterr().err.strip() == "error: --only methods: unknown lqr; declared: pd, rct, rct-da"


def test_parse_refuses_an_empty_dimension():
    raw = {"seeds": [1], "delays": [0.0], "tuning": {"path": "a", "disturbance": "d", "link": "l", "sensing": "s", "seed": 0},
           "methods": {}, "paths": {"a": {"scenario": "step"}}, "disturbances": {"d": {}}, "links": {"l": {}}, "sensors": {"s": {}}}
    with pytest.raises(SpecError, match="^methods: must be a table"):
        parse(raw, {})


def test_worse_than_pd_lists_the_cells_where_rct_da_loses_on_either_axis():
    key = {"path": "step", "disturbance": "vibration", "link": "clean", "sensing": "ideal", "delay": 3.0,
           "status": "ok"}
    rows = [{**key, "seed": 1, "method": "pd", "error_x_max": 29.0, "error_y_max": 1.0},
            {**key, "seed": 1, "method": "rct-da", "error_x_max": 31.0, "error_y_max": 0.5},
            {**key, "seed": 2, "method": "pd", "error_x_max": 29.0, "error_y_max": 1.0},
            {**key, "seed": 2, "method": "rct-da", "error_x_max": 20.0, "error_y_max": 0.9}]
    bad = worse_than_pd(pd.DataFrame(rows))
    assert list(bad.seed) == [1] and list(bad.error_x_max_pd) == [29.0]
