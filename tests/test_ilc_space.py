"""The ILC's map over position (services/ground/ilc.py), for a path without a period: a waypoint mission that
passes the same places again learns the wind field there, and its later passes benefit (issue 20)."""
import numpy as np
import pytest

from services.options import build

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

SIDE, LEG = 1.0, 10.0  # m, s: a 1 m square, 40 s a loop, so a place is passed again 40 s later


@pytest.fixture(scope="module")
def square(tmp_path_factory, reference):
    """rct-da and ilc on the square flown twice and three times (1 s each way, the built-in wind field, which
    depends on place alone)."""
    corners = [(0.0, 0.0), (SIDE, 0.0), (SIDE, SIDE), (0.0, SIDE)]
    rows = ["t,x,y", "0,0,0"] + [f"{2 + LEG * (i + 1)},{corners[(i + 1) % 4][0]},{corners[(i + 1) % 4][1]}"
                                 for i in range(12)]
    csv = tmp_path_factory.mktemp("square") / "square.csv"
    csv.write_text("\n".join(rows) + "\n")

    def fly(controller, loops):
        tree = {"scenario": "waypoints", "waypoints": {"file": str(csv)}, "controller": controller,
                "disturbance_model": "wind-field", "duration": 2 + 4 * LEG * loops, "link": {"delay": 1.0}}
        return build(tree), reference(tree)

    return {(c, n): fly(c, n) for c, n in (("rct-da", 3), ("ilc", 2), ("ilc", 3))}


def _loops(series, n):
    """The rms error (m) of each loop of the square."""
    t, e = series["t"], np.hypot(series["x_d"] - series["x"], series["y_d"] - series["y"])
    return [float(np.sqrt(np.mean(e[(t >= 2 + 4 * LEG * j) & (t < 2 + 4 * LEG * (j + 1))] ** 2))) for j in range(n)]


def test_the_map_over_position_moves_toward_the_force_there_with_each_pass(square):
    """The map's value in a cell is the error PD alone would have there, -F / (the loop's stiffness): against the
    true force, cell by cell, it fits better after the second pass than after the first."""
    fits = []
    for loops in (2, 3):
        opts, (summary, _) = square[("ilc", loops)]
        cells = np.array(summary["rct"]["ilc"]["map"]["cells"])  # x, y (m), the learnt value per axis (m)
        field = opts.make_part("disturbance")
        force = np.array([field.at(x, y) for x, y in cells[:, :2]])
        assert len(cells) >= 60  # most of the square's 5 cm cells, passed again
        fits.append([np.corrcoef(cells[:, 2 + i], -force[:, i])[0, 1] for i in range(2)])
    after_one, after_two = fits
    assert min(after_one) > 0.5 and all(b > a for a, b in zip(after_one, after_two)), fits


def test_a_second_pass_benefits(square):
    """The third loop: better than rct-da's (the same ground without the map, whose later loops are alike) and than
    ilc's own second."""
    rct_da = _loops(square[("rct-da", 3)][1][1], 3)
    ilc = _loops(square[("ilc", 3)][1][1], 3)
    assert ilc[2] < 0.8 * rct_da[2] and ilc[2] < 0.8 * ilc[1], (ilc, rct_da)
