"""JSON schemas of the /view/* channels: Foxglove's well-known types (their JSON-schema layout, the fields used
here) and flat numeric records that the Plot panel plots by field."""
from __future__ import annotations

import json

from services.logger.foxglove import POSE_IN_FRAME_SCHEMA

_num = {"type": "number"}
_int = {"type": "integer"}
_str = {"type": "string"}
_time = {"type": "object", "properties": {"sec": _int, "nsec": _int}}
_vec3 = {"type": "object", "properties": {"x": _num, "y": _num, "z": _num}}
_quat = {"type": "object", "properties": {"x": _num, "y": _num, "z": _num, "w": _num}}
_pose = {"type": "object", "properties": {"position": _vec3, "orientation": _quat}}
_color = {"type": "object", "properties": {"r": _num, "g": _num, "b": _num, "a": _num}}


def _array(item: dict) -> dict:
    return {"type": "array", "items": item}


def _obj(**props) -> dict:
    return {"type": "object", "properties": props}


FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    **_obj(timestamp=_time, parent_frame_id=_str, child_frame_id=_str, translation=_vec3, rotation=_quat),
}

_cube = _obj(pose=_pose, size=_vec3, color=_color)
_arrow = _obj(pose=_pose, shaft_length=_num, shaft_diameter=_num, head_length=_num, head_diameter=_num,
              color=_color)
_line = _obj(type=_int, pose=_pose, thickness=_num, scale_invariant={"type": "boolean"}, points=_array(_vec3),
             color=_color, colors=_array(_color), indices=_array(_int))
_empty = _array({"type": "object"})
SCENE_UPDATE = {
    "title": "foxglove.SceneUpdate",
    **_obj(
        deletions=_array(_obj(timestamp=_time, type=_int, id=_str)),
        entities=_array(_obj(
            timestamp=_time, frame_id=_str, id=_str, lifetime=_time, frame_locked={"type": "boolean"},
            metadata=_array(_obj(key=_str, value=_str)), arrows=_array(_arrow), cubes=_array(_cube),
            spheres=_empty, cylinders=_empty, lines=_array(_line), triangles=_empty, texts=_empty, models=_empty,
        )),
    ),
}

LOG = {"title": "foxglove.Log",
       **_obj(timestamp=_time, level=_int, message=_str, name=_str, file=_str, line=_int)}


def flat(title: str, *numbers: str, strings: tuple[str, ...] = ()) -> dict:
    props = {name: _num for name in numbers}
    props.update({name: _str for name in strings})
    return {"title": title, "type": "object", "properties": props}


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":"), sort_keys=True).encode()


__all__ = ["FRAME_TRANSFORM", "SCENE_UPDATE", "LOG", "POSE_IN_FRAME_SCHEMA", "flat", "schema_bytes"]
