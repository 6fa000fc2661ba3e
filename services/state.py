"""The helicopter's state and controls: the one definition of their fields, order and units.

The plant model integrates `State`, the `Pose` message carries its fields, the controllers read them by name, and
the plant's report columns and the run's time series are built from them. Pure: no imports from the project.
"""
from __future__ import annotations

import operator
from typing import NamedTuple

# (name, unit, meaning), in the state's order.
STATE_FIELDS = (
    # position, world frame north-east-down
    ("x", "m", "north position"), ("y", "m", "east position"), ("z", "m", "down position (altitude is -z)"),
    # velocity, body frame
    ("u", "m/s", "forward velocity"), ("v", "m/s", "rightward velocity"), ("w", "m/s", "downward velocity"),
    # ZYX Euler angles
    ("phi", "rad", "roll"), ("theta", "rad", "pitch"), ("psi", "rad", "heading"),
    # body rates
    ("p", "rad/s", "roll rate"), ("q", "rad/s", "pitch rate"), ("r", "rad/s", "yaw rate"),
)
CONTROL_FIELDS = (
    ("lat", "rad", "lateral cyclic"), ("lon", "rad", "longitudinal cyclic (forward stick is negative)"),
    ("col", "rad", "main rotor collective"), ("ped", "rad", "tail rotor collective (pedal)"),
)

State = NamedTuple("State", [(name, float) for name, _, _ in STATE_FIELDS])
State.__doc__ = "The 12-state, in this order: " + ", ".join(f"{n} [{u}]" for n, u, _ in STATE_FIELDS) + "."
Controls = NamedTuple("Controls", [(name, float) for name, _, _ in CONTROL_FIELDS])
Controls.__doc__ = "The four controls: " + ", ".join(f"{n} [{u}]" for n, u, _ in CONTROL_FIELDS) + "."

STATE_NAMES = State._fields
CONTROL_NAMES = Controls._fields
N_STATE = len(STATE_NAMES)
state_of = operator.attrgetter(*STATE_NAMES)  # the state of anything with these fields (a Pose), as a tuple

# The run's time series (services.inprocess.to_series): the desired and flown path, world velocity, attitude,
# rates, the applied command and the compensation the onboard applied.
SERIES_FIELDS = (
    ("t", "s", "run time"),
    *((f"{name}_d", unit, "desired " + meaning) for name, unit, meaning in STATE_FIELDS[:3]),
    *STATE_FIELDS[:3],
    *((f"v{axis}", "m/s", f"{way} velocity (world frame)") for axis, way in zip("xyz", ("north", "east", "down"))),
    *STATE_FIELDS[6:],
    *CONTROL_FIELDS,
    ("cn_x", "m", "north compensation C_N the onboard applied"),
    ("cn_y", "m", "east compensation C_N"),
)
SERIES = tuple(name for name, _, _ in SERIES_FIELDS)
UNITS = {name: unit for name, unit, _ in (*STATE_FIELDS, *CONTROL_FIELDS, *SERIES_FIELDS)}


def indices(*names: str) -> tuple[int, ...]:
    """Positions of the named fields in the state."""
    return tuple(STATE_NAMES.index(n) for n in names)
