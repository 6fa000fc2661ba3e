"""The Foxglove layout of the live view (docs/foxglove-layout.json), built with foxglove-sdk's layout types.

It names only /view/* topics, which the live server and every logged MCAP carry alike, so it opens either.
Regenerate: `python -m services.viewer.layout docs/foxglove-layout.json`.
"""
from __future__ import annotations

import json
import math
import sys

import foxglove.layouts as fl

from services.ground.trajectory import Circle, FigureEight, Step
from services.viewer import core

FOVY_DEG = 45.0  # the 3-D panel's default field of view
MIN_ASPECT = 0.75  # the narrowest the 3-D panel gets in this layout (width / height), for the horizontal view
LABEL_SIZE = 0.12  # m; the default 0.2 m labels of world, map and heli run into each other near the origin


def path_camera() -> fl.ThreeDeeCameraState:
    """A camera on the centre of the built-in paths (default options) in the `map` frame, far enough back that a
    sphere around all of them fits the view from any angle."""
    pts = [p.sample(p.duration * i / 100)[0] for p in (Step(), Circle(), FigureEight()) for i in range(101)]
    pts = [(x, -y, -z) for x, y, z in pts]  # world (NED) -> map: 180 deg about north
    centre = tuple(0.5 * (min(c) + max(c)) for c in zip(*pts))
    radius = max(math.dist(centre, p) for p in pts) + 0.3  # + the helicopter's size and some tracking error
    half = math.atan(math.tan(math.radians(FOVY_DEG / 2)) * min(1.0, MIN_ASPECT))
    return fl.ThreeDeeCameraState(distance=round(radius / math.sin(half), 2), perspective=True, phi=50.0,
                                  theta_offset=45.0, fovy=FOVY_DEG, target=(0.0, 0.0, 0.0),
                                  target_offset=tuple(round(c, 3) + 0.0 for c in centre))  # no -0.0


def _plot(title: str, *series: tuple[str, str], y_label: str = "") -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, enabled=True, timestamp_method="receiveTime")
               for path, label in series],
        show_legend=True, legend_display="top", x_axis_val="timestamp", y_axis_label=y_label or None))


def panels() -> dict[str, fl.BasePanel]:
    tr, cn, ca = core.TRACK, core.CN, core.CN_APPLIED
    up, down = core.LINK["up"], core.LINK["down"]
    return {
        "3d": fl.ThreeDeePanel(title="helicopter and desired path", config=fl.ThreeDeeConfig(
            follow_tf=core.MAP, follow_mode="follow-pose",
            # Preloading: the transforms of the whole recording, so a seek finds every frame at once.
            scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
                show_label=True, label_size=LABEL_SIZE, enable_preloading=True)),
            transforms={f"frame:{core.MAP}": fl.BaseRendererLayerSettingsTransform(visible=False)},  # = world
            topics={core.SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                    core.POSE: fl.BaseRendererPoseTopicSettings(visible=True)},
            camera_state=path_camera())),
        "position": _plot("position (m)", (f"{tr}.x", "x"), (f"{tr}.x_d", "x desired"), (f"{tr}.y", "y"),
                          (f"{tr}.y_d", "y desired"), y_label="m"),
        "error": _plot("tracking error (cm)", (f"{tr}.ex_cm", "x"), (f"{tr}.ey_cm", "y"),
                       (f"{tr}.exy_cm", "horizontal"), y_label="cm"),
        "cn": _plot("C_N (m)", (f"{cn}.cn_x", "x (ground)"), (f"{cn}.cn_y", "y (ground)"),
                    (f"{ca}.cn_x", "x (flown)"), (f"{ca}.cn_y", "y (flown)"), (f"{ca}.comp", "weight flown")),
        "link": _plot("link delay (ms) and loss (%)", (f"{up}.delay_ms", "up delay"), (f"{down}.delay_ms", "down delay"),
                      (f"{up}.loss_pct", "up loss %"), (f"{down}.loss_pct", "down loss %")),
        "cmd": _plot("commands (rad)", (f"{core.CMD}.lat", "lat"), (f"{core.CMD}.lon", "lon"),
                     (f"{core.CMD}.col", "col"), (f"{core.CMD}.ped", "ped")),
        "faults": fl.LogPanel(title="faults", config=fl.LogConfig(topic_to_render=core.LOG)),
    }


CLASSIC_TYPE = {"ThreeDee": "3D", "Plot": "Plot", "Log": "RosOut"}  # panel type ids of the app's layout files


def _config(panel: fl.BasePanel) -> dict:
    d = json.loads(panel.to_json())
    return {**d["config"], "foxglovePanelTitle": d["title"], "lichtblickPanelTitle": d["title"]}  # each app's key


def layout() -> dict:
    """The layout in the app's import format (configById + mosaic tree: Foxglove's "Import from file" and
    Lichtblick's alike); panel configs from foxglove-sdk's layout types."""
    p = panels()
    ids = {name: f"{CLASSIC_TYPE[json.loads(panel.to_json())['panelType']]}!{name}" for name, panel in p.items()}

    def split(direction: str, first, second, percent: float) -> dict:
        return {"first": first, "second": second, "direction": direction, "splitPercentage": percent}

    left = split("column", ids["3d"], ids["faults"], 75)
    middle = split("column", ids["position"], split("column", ids["error"], ids["cmd"], 50), 33)
    right = split("column", ids["cn"], ids["link"], 50)
    return {"configById": {ids[name]: _config(panel) for name, panel in p.items()},
            "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": split("row", left, split("row", middle, right, 50), 40)}


def layout_json() -> str:
    return json.dumps(layout(), indent=1) + "\n"


if __name__ == "__main__":
    text = layout_json()
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
