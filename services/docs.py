"""The docs' generated tables: the key table from services/graph.py and the options table from services/options.py.

    python -m services.docs            # rewrite the marked blocks in docs/
    python -m services.docs --check    # exit 1 naming each block that differs from the code

A block sits between `<!-- NAME:start -->` and `<!-- NAME:end -->` in its page. A meaning
comes from the code: the comment on the field's line, else the comment above a group of fields, else the entry of
the class docstring that names the field; so documenting an option means commenting it where it is declared.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import re
import sys
import textwrap
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _comments(source: str) -> tuple[dict[int, str], dict[int, str]]:
    """Line -> comment text: comments after code, and comments alone on their line."""
    inline, alone = {}, {}
    lines = source.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            row = tok.start[0]
            text = tok.string.lstrip("#").strip()
            (alone if not lines[row - 1][:tok.start[1]].strip() else inline)[row] = text
    return inline, alone


def _docstring_entries(cls) -> list[tuple[str, str]]:
    """(head, text) per entry of a class docstring written as `name (unit): meaning`, continued indented; an
    entry may hold several, `a (m): ...; b: ...`."""
    doc = cls.__dict__.get("__doc__") or ""
    if doc.startswith(cls.__name__ + "("):  # dataclass's generated signature, not a docstring
        return []
    entries: list[str] = []
    for line in inspect.cleandoc(doc).splitlines():
        if line.startswith(" ") and entries:
            entries[-1] += " " + line.strip()
        elif line.strip():
            entries.append(line.strip())
    parts = [p for e in entries for p in re.split(r"(?:;|\.) (?=\w+(?: \([^)]*\))?: )", e)]
    return [tuple(p.split(": ", 1)) if ": " in p else ("", p) for p in parts]


def _from_docstring(name: str, entries: list[tuple[str, str]]) -> str:
    """The meaning of `name` in its class docstring: the entry it heads or is named in, or the unit it is given in
    a list `a (m), b (s)`."""
    word = re.compile(rf"\b{re.escape(name)}\b(?: \(((?:[^()]|\([^)]*\))*)\))?")
    for head, text in entries:
        m = word.search(head)
        if m:
            return f"{m.group(1)}; {text}" if m.group(1) else text
    for head, text in entries:
        m = word.search(text)
        if m and head:
            return text
        if m and m.group(1):
            return m.group(1)
    return ""


def field_notes(cls) -> dict[str, str]:
    """Each dataclass field's meaning, from the comments and docstring of its declaration."""
    source = textwrap.dedent(inspect.getsource(cls))
    inline, alone = _comments(source)
    rows = {node.target.id: node.lineno for node in ast.parse(source).body[0].body
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)}
    entries = _docstring_entries(cls)
    notes = {}
    for f in dataclasses.fields(cls):
        row = rows.get(f.name, 0)  # 0: declared in a base class, so only the docstring can say
        group = next((alone[r] for r in sorted(alone, reverse=True) if r < row), "")  # a comment over a group
        notes[f.name] = inline.get(row) or group or _from_docstring(f.name, entries)
    return notes


def _fmt(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, str):
        return f'`"{value}"`' if value else '`""`'
    if isinstance(value, (tuple, list)):
        return "`[" + ", ".join(_fmt(v).strip("`") for v in value) + "]`"
    return f"`{value!r}`"


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _rows(cls, prefix: str, skip=()) -> list[str]:
    notes = field_notes(cls)
    return [f"| `{prefix}{f.name}` | {_fmt(_default(f))} | {_cell(notes[f.name])} |"
            for f in dataclasses.fields(cls) if f.name not in skip and not dataclasses.is_dataclass(_default(f))]


def options_table() -> str:
    """Every option by its dotted name, with its default and meaning, one table per option table."""
    from services import parts
    from services.link.config import LinkConfig, LinkPair
    from services.options import TABLES, RunOptions

    head = ["| option | default | meaning |", "|---|---|---|"]
    out = ["### The run's own options", "", *head, *_rows(RunOptions, "", skip=("tables",))]
    sections = [(f"[{name}]", cls, f"{name}.") for name, cls in TABLES.items()]
    sections.append(("[link]: both directions, or one in [link.up] or [link.down]", LinkConfig, "link."))
    sections.append(("[link]: the two hosts' clocks", LinkPair, "link."))
    for kind in parts.KINDS:
        for table, part in sorted(parts.tables(kind).items()):
            if table not in TABLES:
                sections.append((f"[{table}] ({kind} `{part.name}`)", part.config_class, f"{table}."))
    for title, cls, prefix in sections:
        out += ["", f"### {title}", "", *head, *_rows(cls, prefix)]
    return "\n".join(out) + "\n"


def key_notes() -> dict[str, str]:
    """Key suffix -> the comment beside its constant in services/graph.py."""
    from services import graph

    source = inspect.getsource(graph)
    inline, _ = _comments(source)
    notes = {}
    for i, line in enumerate(source.splitlines(), 1):
        m = re.match(r'[A-Z_]+ = "([^"]+)"', line)
        if m and i in inline:
            notes[m.group(1)] = inline[i]
    return notes


def key_table() -> str:
    """Every key of a run (rotorlink/<run>/...), its message, owner and readers, from services/graph.py."""
    from services import graph, messages

    notes = key_notes()
    rows = ["| key | message | put by | read by | note |", "|---|---|---|---|---|"]
    for t in graph.TOPICS.values():
        note = notes.get(t.suffix, "")
        if t.kind == "tap":
            note = inspect.getdoc(graph.tap).split(": ", 1)[1].replace("`service`", t.owner)
        readers = ", ".join(t.readers) or "(logger)"
        rows.append(f"| `{t.suffix}` | `{messages.KINDS[t.kind].__name__}` | {t.owner} | {readers} | "
                    f"{_cell(note)} |")
    rows.append(f"| `{graph.CTL}/<service>` | `{messages.KINDS['status'].__name__}` | that service | launcher | "
                "a service's state: ready, running (progress), done, error; `ctl/launcher`, read by the services: "
                "start, stop, received |")
    return "\n".join(rows) + "\n"


BLOCKS = {"docs/mesh.md": {"keys": key_table}, "docs/options.md": {"options": options_table}}


def replace_block(text: str, name: str, body: str) -> str:
    """`text` with the lines between `<!-- NAME:start -->` and `<!-- NAME:end -->` replaced by `body`."""
    block = re.compile(rf"(<!-- {re.escape(name)}:start -->\n).*?(<!-- {re.escape(name)}:end -->)", re.S)
    if not block.search(text):
        raise ValueError(f"no <!-- {name}:start --> ... <!-- {name}:end --> block")
    return block.sub(lambda m: m.group(1) + body + m.group(2), text)


def render(root: Path = ROOT) -> dict[str, str]:
    """Page -> its text with every generated block rewritten from the code."""
    pages = {}
    for page, blocks in BLOCKS.items():
        text = (root / page).read_text()
        for name, make in blocks.items():
            try:
                text = replace_block(text, name, make())
            except ValueError as exc:
                raise ValueError(f"{page}: {exc}") from None
        pages[page] = text
    return pages


def stale(root: Path = ROOT) -> list[str]:
    """Pages whose generated blocks differ from the code."""
    return [page for page, text in render(root).items() if (root / page).read_text() != text]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.docs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="only compare; exit 1 if a page is out of date")
    args = p.parse_args(argv)
    if args.check:
        pages = stale()
        for page in pages:
            print(f"{page}: generated tables out of date; run python -m services.docs", file=sys.stderr)
        return 1 if pages else 0
    for page, text in render().items():
        (ROOT / page).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
