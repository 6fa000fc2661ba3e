"""Derived Foxglove channel for `heli/pose`: the pose as `foxglove.PoseInFrame` JSON (drives the 3-D panel).

Frames: frame_id "world" is the plant's world frame, NED (x north, y east, z down), positions copied as-is.
Orientation: the quaternion of the body frame w.r.t. world from the Euler angles of `Pose` in the aerospace
ZYX convention (yaw psi about z, then pitch theta about the new y, then roll phi about the new x):
    q = q_z(psi) * q_y(theta) * q_x(phi)     (Hamilton product, rotates body vectors into world)
"""
from __future__ import annotations

import math

import msgspec

SCHEMA_NAME = "foxglove.PoseInFrame"
FRAME_ID = "world"

_num = {"type": "number"}
# Official JSON schema of foxglove.PoseInFrame (github.com/foxglove/schemas, schemas/jsonschema/PoseInFrame.json).
POSE_IN_FRAME_SCHEMA: dict = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of pose",
        },
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "pose": {
            "title": "foxglove.Pose",
            "description": "Pose in 3D space",
            "type": "object",
            "properties": {
                "position": {
                    "title": "foxglove.Vector3",
                    "description": "Point denoting position in 3D space",
                    "type": "object",
                    "properties": {"x": _num, "y": _num, "z": _num},
                },
                "orientation": {
                    "title": "foxglove.Quaternion",
                    "description": "Quaternion denoting orientation in 3D space",
                    "type": "object",
                    "properties": {"x": _num, "y": _num, "z": _num, "w": _num},
                },
            },
        },
    },
}


def euler_zyx_to_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of q_z(psi) * q_y(theta) * q_x(phi); unit norm."""
    cr, sr = math.cos(phi * 0.5), math.sin(phi * 0.5)
    cp, sp = math.cos(theta * 0.5), math.sin(theta * 0.5)
    cy, sy = math.cos(psi * 0.5), math.sin(psi * 0.5)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


class _PoseFields(msgspec.Struct):
    """The fields of a Pose payload the derived channel needs (other fields ignored, fast decode)."""

    stamp_ns: int
    x: float
    y: float
    z: float
    phi: float
    theta: float
    psi: float


_decoder = msgspec.json.Decoder(_PoseFields)
_encoder = msgspec.json.Encoder()


def pose_in_frame(pose_json: bytes) -> bytes:
    """PoseInFrame JSON bytes from a Pose payload; raises ValueError when the payload is not a pose."""
    try:
        p = _decoder.decode(pose_json)
    except msgspec.DecodeError as exc:  # ValidationError is a subclass
        raise ValueError(f"not a pose payload: {exc}") from None
    qx, qy, qz, qw = euler_zyx_to_quaternion(p.phi, p.theta, p.psi)
    sec, nsec = divmod(max(p.stamp_ns, 0), 1_000_000_000)
    return _encoder.encode({
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": FRAME_ID,
        "pose": {"position": {"x": p.x, "y": p.y, "z": p.z},
                 "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
    })
