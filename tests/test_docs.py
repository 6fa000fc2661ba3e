"""The front door: the README stays short, the docs site builds with every link and anchor resolved, its generated
tables equal the code, and nothing cites a file outside the repository."""
import os
import re
import shutil
import subprocess
import sys

from services import docs, graph
from services.analysis.paper import MARK_END, MARK_START

ROOT = docs.ROOT


def test_the_site_builds_strict(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-f", "mkdocs.yml",
                          "-d", str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stdout + out.stderr
    results = (tmp_path / "site" / "results" / "index.html").read_text()
    assert results.count("<td>PD + RCT</td>") == 4  # the paper's table, included from docs/results/results.md


def test_the_generated_tables_equal_the_code():
    assert docs.stale() == [], "run python -m services.docs"


def test_a_drifted_table_is_caught(tmp_path):
    for page in docs.BLOCKS:
        (tmp_path / page).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / page, tmp_path / page)
    mesh = tmp_path / "docs/mesh.md"
    mesh.write_text(mesh.read_text().replace("| `ground/delay` |", "| `ground/delayed` |"))
    assert docs.stale(tmp_path) == ["docs/mesh.md"]


def test_the_key_table_holds_every_key():
    table = docs.key_table()
    for suffix in graph.TOPICS:
        assert f"| `{suffix}` |" in table
    assert "| `ground/delay` | `DelayEstimate` | ground |" in table
    assert "| `tap/onboard` | `Tap` | onboard | logger |" in table


def test_every_option_has_its_default_and_a_meaning():
    rows = [r for r in docs.options_table().splitlines() if r.startswith("| `")]
    assert "| `rct.lr` | `0.05` |" in "\n".join(rows)
    assert "| `link.outages` | `[]` |" in "\n".join(rows)
    undocumented = [r.split(" | ")[0] for r in rows if r.endswith("|  |")]
    assert undocumented == [], "comment these options where they are declared"


def test_the_readme_is_a_short_front_door():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert MARK_START in text and MARK_END in text  # services.analysis paper --readme rewrites it
    assert "make circle" in text and "make test" in text
    for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text):
        assert (ROOT / target).exists(), target


def test_nothing_cites_a_file_outside_the_repository():
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    outside = re.compile("xcell" + "-model|shared/" + "reference|\\.\\./shared/")
    page = re.compile(r"(?<![\w/])delay-" + r"compensation\.md")  # docs/ pages link it as a sibling
    found = []
    for name in files:
        path = ROOT / name
        if path.suffix not in (".py", ".md", ".toml", ".yml", ".cfg", ".txt", "") or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        if outside.search(text) or (not name.startswith("docs/") and name != "mkdocs.yml" and page.search(text)):
            found.append(name)
    assert found == []


def test_the_delay_sweep_block_lives_in_the_rct_da_page():
    # python -m services.analysis.delay_sweep --doc docs/rct-da.md rewrites this block and nothing else.
    text = (ROOT / "docs/rct-da.md").read_text()
    new = docs.replace_block(text, "delay-sweep", "new tables\n")
    assert "<!-- delay-sweep:start -->\nnew tables\n<!-- delay-sweep:end -->" in new
    assert new.split("<!-- delay-sweep:start -->")[0] == text.split("<!-- delay-sweep:start -->")[0]
    assert new.split("<!-- delay-sweep:end -->")[1] == text.split("<!-- delay-sweep:end -->")[1]
    try:
        docs.replace_block("no markers here", "delay-sweep", "x")
    except ValueError as exc:
        assert "delay-sweep:start" in str(exc)
    else:
        raise AssertionError("a page without the block must be refused")
