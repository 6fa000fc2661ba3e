"""Every JSON Schema a viewer is given (each channel of a recorded run.mcap, each channel the --live server
advertises) is valid JSON Schema, holds the messages sent under it, and gives every property a type that the
viewers' schema parser reads. Foxglove and Lichtblick turn a jsonschema channel into fields property by property
(Lichtblick: packages/mcap-support/src/parseJsonSchema.ts) and refuse the whole channel ("Unsupported type
undefined") when one property has no `type`, as msgspec writes a tag field."""
import json

import jsonschema
import pytest

from services import messages as m
from services.logger.reader import iter_records
from services.viewer import core
from services.viewer.replay import file_channels

SCALARS = {"boolean", "string", "number", "integer"}
PER_CHANNEL = 40  # messages validated per channel (its first ones): enough to meet every field, and quick


def unreadable(schema: dict, where: str = "") -> list[str]:
    """What the viewers' parser refuses: a non-object at the root or in a nested object, a property or an array
    item with no supported `type`, an encoding other than base64 on a string (none on an array item)."""
    if schema.get("type") != "object":
        return [f"{where or 'root'}: type {schema.get('type')!r}, expected 'object'"]
    bad = []
    for name, prop in schema.get("properties", {}).items():
        at = f"{where}{name}"
        kind = prop.get("type")
        if kind == "object":
            bad += unreadable(prop, at + ".")
        elif kind == "array":
            item = prop.get("items", {})
            if item.get("type") == "object":
                bad += unreadable(item, at + "[].")
            elif item.get("type") not in SCALARS or "contentEncoding" in item:
                bad.append(f"{at}[]: item {item}")
        elif kind not in SCALARS or prop.get("contentEncoding", "base64") != "base64":
            bad.append(f"{at}: {prop}")
    return bad


def check(schema: dict, messages: list[bytes], name: str) -> None:
    jsonschema.validators.validator_for(schema).check_schema(schema)  # the meta-schema
    assert unreadable(schema) == [], name
    validator = jsonschema.validators.validator_for(schema)(schema)
    for data in messages:
        validator.validate(json.loads(data))


def test_the_rule_catches_a_bare_enum():
    assert unreadable({"type": "object", "properties": {"type": {"enum": ["pose"]}}}) != []
    assert unreadable({"type": "object", "properties": {"a": {"type": "array", "items": {"enum": [1]}}}}) != []
    assert unreadable(core.CHANNELS[core.SCENE]) == []


@pytest.mark.parametrize("kind", sorted(m.KINDS))
def test_every_message_kind_types_its_tag(kind):
    schema = m.json_schema(kind)
    jsonschema.validators.validator_for(schema).check_schema(schema)
    assert schema["properties"]["type"] == {"type": "string", "enum": [kind]}
    assert all("type" in p for p in schema["properties"].values()), kind


@pytest.mark.wall  # the 1x flight it reads
def test_every_channel_of_a_recorded_run(live_wall_run):
    out, _, _ = live_wall_run
    path = str(out / "run.mcap")
    channels = file_channels(path)
    messages: dict[str, list[bytes]] = {}
    for topic, _log_ns, _pub, _seq, data in iter_records(path):
        got = messages.setdefault(topic, [])
        if len(got) < PER_CHANNEL:
            got.append(bytes(data))
    raw = {t.split("/", 2)[2] for t in channels if t.startswith("rotorlink/")}
    for part in ("ctl/", "heli/pose", "heli/cmd", "air/", "ground/", "link/up/stats", "report/"):
        assert any(k.startswith(part) for k in raw), (part, raw)  # the raw keys of every kind are there
    assert set(core.CHANNELS) - {core.FAULT, core.LOG} <= set(channels)  # and the live view's (no fault flown)
    for topic, (name, data) in channels.items():
        schema = json.loads(data)
        assert schema.get("title") == name, topic
        check(schema, messages[topic], topic)


@pytest.mark.wall
def test_every_channel_of_live(live_wall_run):
    _, got, _ = live_wall_run
    advertised = {c["topic"]: c for c in got.channels.values()}
    assert set(advertised) == set(core.CHANNELS)
    by = got.by_topic()
    for topic, ch in advertised.items():
        assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema"), topic
        check(json.loads(ch["schema"]), [d for _, d, _ in by.get(topic, [])[:PER_CHANNEL]], topic)
    assert set(by) >= set(core.CHANNELS) - {core.FAULT, core.LOG}  # messages of every channel were checked


@pytest.mark.parametrize("kind", sorted(m.KINDS))
def test_every_message_refuses_a_non_finite_float_in_any_field(kind):
    """Each type's own finite check (messages._finite_check) gives the generic check's verdicts: a NaN or an
    infinity in any float field, or a negative seq, is refused; the rest is taken."""
    import math

    import msgspec

    cls = m.KINDS[kind]
    fields = msgspec.structs.fields(cls)
    value = {int: 1, float: 1.0, str: "a", bytes: b""}
    good = {f.name: value.get(f.type, []) for f in fields}
    cls(**good)
    floats = [f.name for f in fields if f.type is float]
    for name in floats:
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(ValueError, match=f"field '{name}' must be finite"):
                cls(**{**good, name: bad})
    with pytest.raises(ValueError, match="seq must be >= 0"):
        cls(**{**good, "seq": -1})
