"""Sweeps on dask.distributed (services/sweep): rows equal the single runs, on a LocalCluster and on a scheduler and
a worker started as separate processes; failing points; --resume; the figures."""
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from services.inprocess import run
from services.options import build
from services.sweep import SpecError, parse_spec, points
from services.sweep.__main__ import main as sweep_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = """
scenario = "circle"
seeds = [0, 1]
[base]
duration = 6.0
"rct.lr" = 0.08
[grid]
controller = ["pd", "rct"]
"link.delay" = [0.0, 0.3]
"""
METRICS = ("error_x_rms", "error_x_max", "error_y_rms", "error_y_max")


def write(path, text):
    path.write_text(textwrap.dedent(text))
    return str(path)


def rows(out):
    with open(os.path.join(out, "results.jsonl")) as f:
        return [json.loads(line) for line in f]


def check_rows_equal_single_runs(spec_path, out):
    got = {r["point"]: r for r in rows(out)}
    pts = points(parse_spec(__import__("tomllib").loads(open(spec_path).read())))
    assert len(got) == len(pts) == 8
    for p in pts:
        r = got[p.id]
        assert r["status"] == "ok", r["error"]
        e = run(build(p.tree))[0]["error_cm"]
        want = (e["x"]["rms"], e["x"]["max"], e["y"]["rms"], e["y"]["max"])
        assert np.allclose([r[m] for m in METRICS], want, rtol=0, atol=1e-9)
        assert r["seed"] == p.seed and r["controller"] == p.varied["controller"]
        assert r["link.delay"] == p.varied["link.delay"]
        # rct.lr is left out of the pd points (PD flies no RCT) and applied at the rct ones
        opts = json.loads(r["summary"])["options"]
        assert (opts["rct"]["lr"] == 0.08) == (p.varied["controller"] == "rct")


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    spec = write(d / "spec.toml", SPEC)
    out = str(d / "out")
    assert sweep_main([spec, "-o", out, "--workers", "2", "--quiet"]) == 0
    return spec, out


def test_local_cluster_rows_equal_the_single_runs(local_sweep):
    check_rows_equal_single_runs(*local_sweep)


def test_results_files_and_figures(local_sweep):
    import csv

    import pyarrow.parquet as pq

    _, out = local_sweep
    with open(os.path.join(out, "results.csv"), newline="") as f:
        table = list(csv.DictReader(f))
    assert list(table[0])[:4] == ["point", "controller", "link.delay", "seed"]
    assert {"error_x_rms", "error_x_max", "error_y_rms", "error_y_max", "wall_s", "status", "summary"} <= set(table[0])
    assert len(table) == 8 and all(r["status"] == "ok" for r in table)
    pq_rows = pq.read_table(os.path.join(out, "results.parquet")).to_pylist()
    assert [r["error_x_max"] for r in pq_rows] == pytest.approx([float(r["error_x_max"]) for r in table], abs=1e-12)
    for name in ("sweep_controller.png", "sweep_link_delay.png", "heatmap_controller_link_delay.png",
                 "stability.png"):
        assert os.path.getsize(os.path.join(out, name)) > 1000
    assert "| rct | all |" in open(os.path.join(out, "stability.md")).read()


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_external_scheduler_and_worker_processes(local_sweep, tmp_path):
    spec, _ = local_sweep
    port = free_port()
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    env = {**os.environ, "PYTHONPATH": ROOT}  # the worker imports this checkout's services
    procs = []
    try:
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                       "--no-dashboard"], cwd=tmp_path, env=env, start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--nworkers", "1", "--nthreads",
                                       "1", "--no-dashboard", "--host", "127.0.0.1"], cwd=tmp_path, env=env,
                                      start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # wait for the scheduler's port
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        out = str(tmp_path / "out")
        assert sweep_main([spec, "-o", out, "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet",
                           "--no-figures"]) == 0
        check_rows_equal_single_runs(spec, out)
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


PLUGIN = '''
from dataclasses import dataclass


class Zero:
    """A compensator written outside the project: no compensation, ever."""

    def __init__(self, config, ctx):
        pass

    def step(self, now, fix):
        return (0.0, 0.0), (0.0, 0.0)


class Boom:
    @dataclass(frozen=True)
    class Config:
        fail_at: float = 1e9  # s

    def __init__(self, config, ctx):
        self.fail_at = config.fail_at

    def step(self, now, fix):
        if now.t >= self.fail_at:
            raise RuntimeError(f"boom at t = {now.t:g} s")
        return (0.0, 0.0), (0.0, 0.0)
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    d = tmp_path / "plugins"
    d.mkdir()
    (d / "mycomp.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(d))  # LocalCluster workers inherit sys.path
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(d), ROOT]))
    return d


def test_failing_point_is_recorded_and_resume_skips_the_done_ones(plugin_dir, tmp_path):
    spec = write(tmp_path / "boom.toml", """
        scenario = "step"
        seeds = [3]
        [base]
        duration = 4.0
        controller = "mycomp:Boom"
        [grid]
        "plugin.compensator.fail_at" = [1e9, 2.0]
        "link.delay" = [0.0, 0.2]
    """)
    out = str(tmp_path / "out")
    assert sweep_main([spec, "-o", out, "--workers", "1", "--quiet", "--no-figures"]) == 1  # some failed
    first = rows(out)
    assert len(first) == 4
    bad = [r for r in first if r["status"] != "ok"]
    assert len(bad) == 2 and all(r["plugin.compensator.fail_at"] == 2.0 for r in bad)
    assert all("RuntimeError: boom at t = 2 s" in r["error"] and np.isnan(r["error_x_max"]) for r in bad)
    ok = [r for r in first if r["status"] == "ok"]
    assert len(ok) == 2 and all(np.isfinite(r["error_x_max"]) for r in ok)
    with open(os.path.join(out, "results.csv")) as f:
        assert sum(1 for _ in f) == 5  # header + every point, the failing ones too

    # --resume: the two done points are not flown again, the failing ones are
    assert sweep_main([spec, "-o", out, "--workers", "1", "--quiet", "--no-figures", "--resume"]) == 1
    again = rows(out)
    assert len(again) == 6
    assert sorted(r["point"] for r in again[4:]) == sorted(r["point"] for r in bad)


def test_compensator_from_outside_the_project_returning_zeros_flies_pd_exactly(plugin_dir, tmp_path):
    out = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "services.launch", "circle", "--in-process", "--duration", "10",
                    "--controller", "mycomp:Zero", "--seed", "2", "--delay", "0.3", "--out", str(out)],
                   cwd=tmp_path, env=os.environ, check=True, capture_output=True, timeout=120)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "mycomp:Zero" and summary["rct"]["fixes_used"] > 90
    got = np.load(out / "timeseries.npz")
    _, pd = run(build({"scenario": "circle", "controller": "pd", "duration": 10.0, "seed": 2,
                       "link": {"delay": 0.3}}))
    for k in pd:
        assert np.array_equal(got[k], pd[k]), k


def test_mesh_point_equals_the_in_process_row(tmp_path):
    spec = write(tmp_path / "mesh.toml", """
        scenario = "circle"
        seeds = [1]
        [base]
        duration = 2.0
        logger = false
        [grid]
        controller = ["rct"]
    """)
    out = str(tmp_path / "out")
    assert sweep_main([spec, "-o", out, "--workers", "1", "--quiet", "--no-figures", "--mesh"]) == 0
    (r,) = rows(out)
    assert r["status"] == "ok", r["error"]
    assert json.loads(r["summary"])["mode"] == "mesh"
    assert os.path.exists(os.path.join(out, "runs", r["point"], "summary.json"))
    e = run(build({"scenario": "circle", "controller": "rct", "duration": 2.0, "seed": 1}))[0]["error_cm"]
    assert np.allclose([r[m] for m in METRICS], [e["x"]["rms"], e["x"]["max"], e["y"]["rms"], e["y"]["max"]],
                       rtol=0, atol=1e-9)


@pytest.mark.parametrize("spec, needle", [
    ({"seeds": [0]}, "scenario"),
    ({"scenario": "circle", "seeds": []}, "seeds"),
    ({"scenario": "circle", "grid": {"link.delay": 1.0}}, "grid.link.delay"),
    ({"scenario": "circle", "grid": {"link.delay": [0.0, -1.0]}}, "link.delay = -1.0"),
    ({"scenario": "circle", "grid": {"rct.kp": [2.0]}, "base": {"controller": "rct"}}, "rct.kp"),
    ({"scenario": "circle", "random": {"samples": 2, "link.jitter": {"gauss": [0, 1]}}}, "random.link.jitter"),
    ({"scenario": "circle", "extra": 1}, "extra"),
])
def test_a_bad_spec_fails_before_any_run_naming_the_key(spec, needle):
    with pytest.raises(SpecError, match=needle.replace(".", r"\.")):
        points(parse_spec(spec))


def test_random_draws_are_seeded_and_crossed_with_the_grid():
    spec = parse_spec({"scenario": "circle", "seeds": [0, 1], "grid": {"controller": ["pd", "rct"]},
                       "random": {"samples": 3, "seed": 5, "link.jitter": {"uniform": [0.0, 0.1]},
                                  "disturbance.freq": {"choice": [0.01, 0.03]}}})
    a, b = points(spec), points(spec)
    assert len(a) == 2 * 3 * 2 and [p.id for p in a] == [p.id for p in b]
    jit = {p.varied["link.jitter"] for p in a}
    assert len(jit) == 3 and all(0.0 <= j <= 0.1 for j in jit)
    assert all(p.tree["link"]["jitter"] == p.varied["link.jitter"] for p in a)


def test_stability_boundary_is_the_smallest_delay_where_the_compensator_stops_beating_pd(tmp_path):
    from services.analysis.sweep import analyse

    rows_ = []
    for seed in (0, 1, 2):
        for d, rct in ((0.0, 4.0), (1.0, 6.0), (2.0, 11.0), (3.0, 9.0)):
            for c, err in (("pd", 10.0), ("rct", rct)):
                rows_.append({"point": f"{c}{d}{seed}", "controller": c, "link.delay": d, "seed": seed,
                              "error_x_rms": err / 2, "error_x_max": err + seed, "error_y_rms": 1.0,
                              "error_y_max": 1.0, "wall_s": 1.0, "status": "ok", "error": "", "summary": ""})
    with open(tmp_path / "results.jsonl", "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows_)
    (tmp_path / "spec.json").write_text(json.dumps({"varied": ["controller", "link.delay"],
                                                    "grid": ["controller", "link.delay"]}))
    lines = analyse(str(tmp_path))
    assert "stability boundary of rct (all): 2 s" in lines
    (b,) = json.loads((tmp_path / "stability.json").read_text())
    assert b["boundary_s"] == 2.0 and b["median_max_cm"] == [5.0, 7.0, 12.0, 10.0]


def test_options_of_a_part_not_flown_are_left_out_and_the_same_runs_flown_once():
    spec = parse_spec({"scenario": "circle", "seeds": [0], "grid": {"controller": ["pd", "rct"],
                                                                   "rct.lr": [0.02, 0.05]}})
    pts = points(spec)
    assert len(pts) == 3  # pd once, rct twice
    (pd,) = [p for p in pts if p.varied["controller"] == "pd"]
    assert pd.dropped == ("rct.lr",) and "rct" not in pd.tree
    assert sorted(p.tree["rct"]["lr"] for p in pts if p.varied["controller"] == "rct") == [0.02, 0.05]


def test_stability_boundary_per_option_with_pd_flown_once(tmp_path):
    from services.analysis.sweep import boundaries

    rows_ = [{"controller": "pd", "link.delay": d, "rct.lr": None, "error_x_max": 10.0, "error_y_max": 1.0}
             for d in (0.0, 1.0, 2.0)]
    for lr, errs in ((0.02, (3.0, 4.0, 5.0)), (0.05, (2.0, 20.0, 30.0))):
        rows_ += [{"controller": "rct", "link.delay": d, "rct.lr": lr, "error_x_max": e, "error_y_max": 1.0}
                  for d, e in zip((0.0, 1.0, 2.0), errs)]
    found = {b["others"]["rct.lr"]: b["boundary_s"] for b in boundaries(rows_, ["controller", "link.delay", "rct.lr"])}
    assert found == {0.02: None, 0.05: 1.0}
