"""Which services share one OS process on the mesh: the option `processes` (docs/mesh.md, "Composed processes").

The option is a preset, several presets joined by ',', or a table {process name: [services]}:
- "auto" (the default): in sim clock the aircraft is composed (the fastest correct grouping, measured in
  docs/performance.md); at 1x every service keeps a process of its own (isolation for the failsafes);
- "separate": one process per service;
- "aircraft": the plant and the onboard; "station": the ground and the logger; "flight": the ground, the onboard
  and the plant (every lockstep hop local).
A group hosts two or more of the run's services, and a service is in at most one group. Pure: names in, groups out.
"""
from __future__ import annotations

from services import graph

PRESETS = {"aircraft": ("plant", "onboard"), "station": ("ground", "logger"),
           "flight": ("ground", "onboard", "plant")}
AUTO, SEPARATE = "auto", "separate"
RESERVED = ("launcher", *graph.SERVICES, *graph.OBSERVERS)  # identities of their own: not a group's name


def check(value) -> dict[str, tuple[str, ...]]:
    """The groups the option names (for "auto", none: the clock decides, see `groups`); ValueError names the
    field."""
    if isinstance(value, str):
        if value in (AUTO, SEPARATE):
            return {}
        names = [v.strip() for v in value.split(",")]
        unknown = [n for n in names if n not in PRESETS]
        if unknown:
            raise ValueError(f"processes: unknown group {unknown[0]!r}; choose {', '.join(PRESETS)} (joined by ','), "
                             f"{AUTO}, {SEPARATE}, or a table {{name = [services]}}")
        table = {n: PRESETS[n] for n in names}
    elif isinstance(value, dict):
        table = value
    else:
        raise ValueError(f"processes: expected a group name or a table {{name = [services]}}, got {value!r}")
    out: dict[str, tuple[str, ...]] = {}
    where: dict[str, str] = {}
    for name, members in table.items():
        field = f"processes.{name}"
        if not isinstance(name, str) or not name.isidentifier() or name in RESERVED:
            raise ValueError(f"{field}: a group's name is a plain word other than a service's "
                             f"({', '.join(RESERVED)})")
        if not isinstance(members, (list, tuple)) or not all(isinstance(m, str) for m in members):
            raise ValueError(f"{field}: expected a list of services, got {members!r}")
        for m in members:
            if m not in graph.SERVICES:
                raise ValueError(f"{field}: unknown service {m!r}; choose from {', '.join(graph.SERVICES)}")
            if m in where:
                raise ValueError(f"{field}: {m!r} is already in group {where[m]!r} (a service is in one process)")
            where[m] = name
        if len(set(members)) < 2:
            raise ValueError(f"{field}: a group hosts two or more services, got {list(members)}")
        out[name] = tuple(members)
    return out


def groups(value, clock: str, names) -> dict[str, tuple[str, ...]]:
    """The groups of a run with these services (`names`): members it does not have are left out, and a group
    left with one member is that service's own process."""
    chosen = check(value)
    if value == AUTO and clock == "sim":
        chosen = {"aircraft": PRESETS["aircraft"]}
    out = {}
    for g, members in chosen.items():
        kept = tuple(m for m in members if m in names)
        if len(kept) >= 2:
            out[g] = kept
    return out


def layout(names, chosen: dict[str, tuple[str, ...]]) -> list[tuple[str, tuple[str, ...]]]:
    """(process name, its services) in launch order: a group where its first member would start."""
    group_of = {m: g for g, members in chosen.items() for m in members}
    out, seen = [], set()
    for n in names:
        g = group_of.get(n)
        if g is None:
            out.append((n, (n,)))
        elif g not in seen:
            seen.add(g)
            out.append((g, tuple(m for m in names if group_of.get(m) == g)))
    return out
