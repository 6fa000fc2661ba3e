"""Analysis from MCAP: metrics equal the in-process summary, fast column reads equal the mcap reader, figures,
compare, errors. Logs are made without the mesh (services.analysis.synth)."""
import json
import os
import shutil

import numpy as np
import pytest

from services.analysis.__main__ import compare, main, report
from services.analysis.fastread import read_columns
from services.analysis.synth import record_run
from services.inprocess import run
from services.logger.reader import iter_records, read_metadata
from services.options import build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

LINK = {"delay": 0.1, "jitter": 0.04, "loss": 5.0, "duplicate": 3.0}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    out = {}
    for name, tree in {"lossy": {"scenario": "circle", "duration": 40.0, "link": LINK},
                       "clean": {"scenario": "circle", "duration": 40.0}}.items():
        opts = build(tree)
        path = str(d / f"{name}.mcap")
        summary, series = record_run(opts, path, run=name)
        out[name] = (opts, path, summary, series)
    return out


def test_synth_run_is_the_in_process_run(logs):
    opts, _, summary, series = logs["lossy"]
    ref_summary, ref_series = run(opts)
    assert summary["error_cm"] == ref_summary["error_cm"]
    assert summary["link"] == ref_summary["link"]
    np.testing.assert_array_equal(series["x"], ref_series["x"])


def test_metrics_from_mcap_equal_the_summary(logs, tmp_path):
    for opts, path, summary, _ in logs.values():
        m = report(path, str(tmp_path / opts.scenario), figures=False)
        with open(tmp_path / opts.scenario / "metrics.json") as f:
            assert json.load(f)["error_cm"] == m["error_cm"]
        for key in ("scenario", "controller", "delay_s", "seed", "mode", "clock"):
            assert m[key] == summary[key], key
        assert m["sim_s"] == pytest.approx(summary["sim_s"], abs=1e-12)
        for axis in "xy":
            for stat in ("rms", "max"):
                assert m["error_cm"][axis][stat] == pytest.approx(summary["error_cm"][axis][stat], abs=1e-9)
        assert m["link"] == summary["link"]


def test_measured_link_matches_the_link_core(logs, tmp_path):
    opts, path, summary, _ = logs["lossy"]
    m = report(path, str(tmp_path), figures=False)
    for d in ("up", "down"):
        got, core = m["link_measured"][d], summary["link"][d]
        assert got["sent"] == core["sent"] == opts.n_samples
        assert got["delivered"] == core["delivered"]
        assert got["lost"] == core["dropped"] > 0
        assert got["duplicated"] == core["duplicated"] > 0
        delay = got["delay_s"]
        assert opts.link.up.delay - 0.04 - 1e-9 <= delay["min"] <= delay["max"] <= 0.1 + 0.04 + 1e-9
        assert delay["mean"] == pytest.approx(core["mean_delay_s"], abs=1e-6)


def test_fast_columns_equal_the_mcap_reader(logs):
    _, path, _, _ = logs["lossy"]
    topics = {"rotorlink/lossy/ground/gps": False, "rotorlink/lossy/heli/pose": True, "rotorlink/lossy/none": True}
    cols = read_columns(path, topics)
    assert len(cols["rotorlink/lossy/none"]) == 0
    for topic, with_data in topics.items():
        rows = list(iter_records(path, [topic]))
        c = cols[topic]
        assert c.log_ns.tolist() == [r[1] for r in rows]
        assert c.publish_ns.tolist() == [r[2] for r in rows]
        assert c.seq.tolist() == [r[3] for r in rows]
        if with_data:
            assert c.data == [r[4] for r in rows]


def test_run_metadata(logs):
    opts, path, _, _ = logs["lossy"]
    meta = read_metadata(path)["run"]
    assert build(json.loads(meta["options_json"])) == opts
    assert meta["run"] == "lossy" and meta["scenario"] == "circle" and meta["controller"] == "pd"
    assert {"seed", "mode", "clock", "version", "git_revision"} <= set(meta)


def test_report_cli_writes_metrics_and_figures(logs, tmp_path, capsys):
    _, path, _, _ = logs["lossy"]
    run_dir = tmp_path / "run1"
    run_dir.mkdir()
    shutil.copy(path, run_dir / "run.mcap")
    assert main(["report", str(run_dir), "-o", str(tmp_path / "rep")]) == 0
    assert "x rms" in capsys.readouterr().out
    for name in ("metrics.json", "position.png", "error.png", "path.png", "link.png"):
        with open(tmp_path / "rep" / name, "rb") as f:
            head = f.read(8)
        assert name.endswith(".json") or head == b"\x89PNG\r\n\x1a\n", name


def test_compare_table_and_figures(logs, tmp_path, capsys):
    dirs = []
    for name in ("clean", "lossy"):
        d = tmp_path / name
        d.mkdir()
        shutil.copy(logs[name][1], d / "run.mcap")
        dirs.append(str(d))
    assert main(["compare", *dirs, "-o", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert out == md
    lines = md.strip().splitlines()
    assert len(lines) == 4 and "| clean | circle | pd | 0 |" in lines[2] and "| lossy | circle | pd | 0.1 |" in lines[3]
    e = logs["clean"][2]["error_cm"]["x"]
    assert f"{e['rms']:.2f} | {e['max']:.2f}" in lines[2]
    for name in ("compare_error.png", "compare_path.png"):
        assert os.path.getsize(tmp_path / "cmp" / name) > 1000
    # plain files work as well
    assert "lossy.mcap" in compare([logs["clean"][1], logs["lossy"][1]], str(tmp_path / "cmp2"), figures=False)


def test_bad_inputs_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["report", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert "bad.mcap" in capsys.readouterr().err
    assert main(["compare", str(tmp_path), "-o", str(tmp_path / "o")]) == 2
    assert "without run.mcap" in capsys.readouterr().err


def test_paper_results_from_logs_rewrite_the_readme_block(tmp_path):
    from services.analysis.paper import MARK_END, MARK_START, RUNS, paper

    for scenario in ("step", "circle"):
        for name, controller, delay in RUNS:
            d = tmp_path / "runs" / f"{scenario}-{name}"
            d.mkdir(parents=True)
            opts = build({"scenario": scenario, "controller": controller, "duration": 8.0, "link": {"delay": delay}})
            record_run(opts, str(d / "run.mcap"))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{MARK_START}\nold table\n{MARK_END}\nrest\n")
    text = paper(str(tmp_path), str(readme), reuse=True)
    doc = readme.read_text()
    assert "old table" not in doc and text in doc and doc.startswith("intro") and doc.endswith("rest\n")
    assert text.count("\n| step |") + text.count("\n| circle |") == 6
    for png in ("step.png", "circle_path.png", "circle_error.png"):
        assert (tmp_path / png).stat().st_size > 10_000
