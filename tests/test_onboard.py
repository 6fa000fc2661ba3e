import os

import control
import numpy as np
import pytest

from services.onboard.controller import ControllerConfig, OnboardController, Reference
from services.onboard.linear import REFERENCE_A, REFERENCE_B, design, jacobians
from services.plant.model import Helicopter


@pytest.fixture(scope="module")
def lin():
    return design()


def test_linearisation_agrees_with_finite_differences_of_the_plant(lin):
    heli = Helicopter()
    x0 = np.array(lin.trim_state)
    u0 = np.array(lin.trim_controls)
    f0 = np.array(heli.derivative(x0, u0))
    gen = np.random.default_rng(0)
    for _ in range(5):
        dx = gen.normal(size=12) * 1e-6
        du = gen.normal(size=4) * 1e-6
        actual = np.array(heli.derivative(x0 + dx, u0 + du)) - f0
        predicted = lin.A_full @ dx + lin.B_full @ du
        assert np.allclose(actual, predicted, rtol=1e-3, atol=1e-11)
    # a different step size gives the same Jacobian
    A2, B2 = jacobians(heli, x0, u0, eps=1e-5)
    assert np.allclose(A2, lin.A_full, rtol=1e-4, atol=1e-6)
    assert np.allclose(B2, lin.B_full, rtol=1e-4, atol=1e-6)


def test_closed_loop_is_stable(lin):
    assert np.all(np.linalg.eigvals(lin.A) .real <= 1e-9)  # open loop: damped or neutral
    sysd = control.c2d(control.ss(lin.A, lin.B, np.eye(6), 0), lin.dt, "zoh")
    assert np.max(np.abs(np.linalg.eigvals(sysd.A - sysd.B @ lin.K))) < 1.0
    assert np.all(lin.closed_loop_eigs.real < 0)
    # the continuous design would be stable too
    Kc, _, _ = control.lqr(lin.A, lin.B, lin.Q, lin.R)
    assert np.all(np.linalg.eigvals(lin.A - lin.B @ Kc).real < 0)


# Dominant entries (rate damping, cross-coupling, control moments, +-g, rotor force) of docs/model.md §3.
DOMINANT_A = [(2, 2), (2, 3), (3, 2), (3, 3), (4, 0), (5, 1), (4, 2), (5, 3), (0, 2), (1, 3)]
DOMINANT_B = [(2, 0), (2, 1), (3, 0), (3, 1), (4, 0), (4, 1), (5, 0), (5, 1)]


def test_linear_model_matches_the_derived_model_in_its_dominant_entries(lin):
    for i, j in DOMINANT_A:
        assert lin.A[i, j] == pytest.approx(REFERENCE_A[i, j], rel=0.15), (i, j)
    for i, j in DOMINANT_B:
        assert lin.B[i, j] == pytest.approx(REFERENCE_B[i, j], rel=0.15), (i, j)
    # Documented differences (docs/model.md §3): the tail rotor, absent from the derived model, adds side-velocity
    # damping A[5,5] and a v -> p coupling A[3,5]; both are small next to the entries above.
    assert -0.5 < lin.A[5, 5] < -0.05
    assert abs(lin.A[3, 5]) < 1.0


def test_commands_are_saturated_and_finite(lin):
    ctl = OnboardController(lin=lin)
    state = list(lin.trim_state)
    far = Reference(x_d=100.0, y_d=-100.0, z_d=-50.0)
    lat, lon, col, ped = ctl.command(state, far)
    assert abs(lat) <= 0.096 and abs(lon) <= 0.096 and abs(col) <= 0.183 and abs(ped) <= 0.38
    state[8] = 3.0  # large heading error
    assert abs(ctl.command(state, Reference())[3]) <= 0.38


def test_compensation_acts_as_a_reference_shift(lin):
    ctl = OnboardController(lin=lin)
    s = list(lin.trim_state)
    shifted = ctl.command(s, Reference(x_d=0.1, vx_d=0.01))
    compensated = ctl.command(s, Reference(cn_x=0.1, cn_dot_x=0.01))
    assert shifted == compensated


def test_bad_controller_option_is_named():
    with pytest.raises(ValueError, match="kp"):
        ControllerConfig(kp=-1.0)


def test_the_design_needs_no_python_control_and_matches_it_bit_for_bit():
    import subprocess
    import sys

    import control

    from services.onboard.linear import augmented, design

    d = design(delay=2)
    sysd = control.c2d(control.ss(d.A, d.B, np.eye(6), 0), d.dt, "zoh")
    Az, Bz = augmented(d.A, d.B, d.dt, 0)
    assert np.array_equal(Az, np.asarray(sysd.A)) and np.array_equal(Bz, np.asarray(sysd.B))
    Az, Bz = augmented(d.A, d.B, d.dt, 2)
    Qz = np.zeros((10, 10))
    Qz[:6, :6] = d.Q
    K, _, _ = control.dlqr(Az, Bz, Qz, d.R)
    assert np.array_equal(np.asarray(K), d.K)
    code = ("import sys; from services.onboard.core import make_onboard; from services.options import build; "
            "make_onboard(build({'scenario': 'circle'})); print('control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # the onboard's start-up path does not load python-control


def test_the_gain_is_read_back_from_the_disk_cache_bit_for_bit_and_without_scipy(tmp_path, monkeypatch):
    import subprocess
    import sys

    from services import diskcache
    from services.onboard.linear import gain

    monkeypatch.setenv(diskcache.ENV, str(tmp_path))
    d = design(delay=2)  # computed: the cache was empty
    direct = gain(d.A, d.B, d.dt, d.delay, d.Q, d.R)
    assert d.K.tobytes() == direct.tobytes()
    (path,) = tmp_path.glob("lqr-*.npy")
    code = ("import sys; from services.onboard.linear import design; "
            "sys.stdout.write(design(delay=2).K.tobytes().hex() + ' ' + str('scipy' in sys.modules))")
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, diskcache.ENV: str(tmp_path)}).stdout.split()
    assert got == [direct.tobytes().hex(), "False"]  # read back: the same bits, and scipy never imported
    path.write_bytes(b"\x93NUMPY garbage")
    assert design(delay=2).K.tobytes() == direct.tobytes()  # a corrupt file is computed again
    assert design(delay=3).K.tobytes() != direct.tobytes()  # another input, another entry
    assert len(list(tmp_path.glob("lqr-*.npy"))) == 2


def test_the_suite_flies_with_its_own_disk_cache():
    """tests/conftest.py: a fresh cache directory per run of the suite, so no result rests on the machine's."""
    from services import diskcache

    d = diskcache.directory()
    assert os.environ.get("ROTORLINK_CACHE_HERMETIC") == "1" and os.path.isdir(d)
    assert not os.path.abspath(d).startswith(os.path.join(os.path.expanduser("~"), ".cache"))
