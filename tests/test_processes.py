"""Composed processes (option `processes`, services/processes.py): the groupings and their checks at start, the
composed identity's rules, and the shell holding each composed service to its own keys. The flights of composed
runs are in tests/test_mesh.py (equal to the in-process loop, streams equal to an uncomposed run's) and
tests/test_security.py (an outsider refused or denied)."""
import argparse
import subprocess
import sys

import pytest

from services import processes
from services.mesh import security
from services.options import OptionError, build

NAMES = ["logger", "ground", "onboard", "plant"]


def test_presets_and_tables_group_the_services():
    assert processes.groups("auto", "sim", NAMES) == {"aircraft": ("plant", "onboard")}
    assert processes.groups("auto", "wall", NAMES) == {}  # at 1x each service keeps its own process
    assert processes.groups("separate", "sim", NAMES) == {}
    assert processes.groups("aircraft,station", "wall", NAMES) == {"aircraft": ("plant", "onboard"),
                                                                   "station": ("ground", "logger")}
    assert processes.groups("station", "sim", ["ground", "onboard", "plant"]) == {}  # no logger: ground alone
    table = {"flight": ["ground", "onboard", "plant"]}
    assert processes.layout(NAMES, processes.groups(table, "sim", NAMES)) == [
        ("logger", ("logger",)), ("flight", ("ground", "onboard", "plant"))]


@pytest.mark.parametrize("value, field", [
    ("air", "processes: unknown group 'air'"),
    ({"a": ["plant", "onboard"], "b": ["onboard", "ground"]}, "processes.b: 'onboard' is already in group 'a'"),
    ({"a": ["plant", "radar"]}, "processes.a: unknown service 'radar'"),
    ({"a": ["plant"]}, "processes.a: a group hosts two or more"),
    ({"plant": ["plant", "onboard"]}, "processes.plant: a group's name"),
    (3, "processes: expected a group name or a table"),
])
def test_a_bad_grouping_fails_at_start_naming_the_field(value, field):
    with pytest.raises(OptionError) as exc:
        build({"scenario": "step", "mode": "mesh", "processes": value})
    assert str(exc.value).startswith(field)


def test_the_command_line_says_one_line_and_exits_2(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_text('[processes]\nair = ["plant", "onboard"]\nstation = ["ground", "plant"]\n')
    for args in (["--processes", "air"], ["--config", str(cfg)]):
        proc = subprocess.run([sys.executable, "-m", "services.launch", "step", "--out", str(tmp_path / "o"),
                               *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "processes" in lines[0], lines
    with pytest.raises(OptionError, match="processes: only a mesh run"):
        build({"scenario": "step", "processes": "aircraft"})


def test_the_composed_identity_may_put_and_read_what_its_services_may(tmp_path):
    auth = security.make_credentials(str(tmp_path), {"aircraft": ["plant", "onboard"]})
    ids = security.load_credentials(auth)
    assert ids["aircraft"]["members"] == ["plant", "onboard"]
    assert "plant" not in ids and "onboard" not in ids  # composed away: no credential nobody would use
    groups = security.composed(auth)
    assert set(security.owned("aircraft", groups)) == set(security.owned("plant")) | set(security.owned("onboard"))
    assert set(security.reads("aircraft", groups)) == set(security.reads("plant")) | set(security.reads("onboard"))
    rules = {r["id"]: r for r in security.settings("ground", "r", auth_dir=auth)["access_control"]["rules"]}
    assert rules["put-aircraft"]["key_exprs"] == ["rotorlink/r/" + s for s in security.owned("aircraft", groups)]
    assert "put-plant" not in rules  # nobody may join as the plant


def test_a_composed_service_is_held_to_its_own_keys(tmp_path):
    from services.mesh.shell import Shell

    opts = tmp_path / "options.json"
    opts.write_text(__import__("json").dumps(build({"scenario": "step", "mode": "mesh"}).to_tree()))
    args = argparse.Namespace(run="r", options=str(opts), expect="plant,onboard", cpus=None)
    shell = Shell("plant", args, node=None, composed=True)
    with pytest.raises(security.SecurityError, match="plant may not put 'heli/cmd'"):
        shell.publisher("heli/cmd")
    with pytest.raises(security.SecurityError, match="plant may not read 'heli/pose'"):
        shell.subscribe("heli/pose")
