"""A PID in the model file equals its state-space form (python-control's ``c2d`` of the
continuous PID, and the difference equations written out here)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from confaudit.errors import ModelError
from confaudit.model.file import dumps_model, loads_model, same_model

C2D = {"forward-euler": "euler", "backward-euler": "backward_diff", "tustin": "tustin"}
TS = 0.02


def _pid_file(gains: str, method: str, extra: str = "", plant: str = "") -> str:
    return f'sample_time = {TS}\n{plant}[pid]\n{gains}\ndiscretisation = "{method}"\n{extra}'


def _response(A, B, C, D, z: complex) -> np.ndarray:
    n = A.shape[0]
    return C @ np.linalg.solve(z * np.eye(n) - A, B) + D


def _continuous_pid(kp: float, ki: float, kd: float, tf: float) -> control.TransferFunction:
    s = control.tf("s")
    return kp + ki / s + kd * s / (tf * s + 1)


POINTS = [np.exp(1j * w) for w in (0.01, 0.3, 1.0, 2.5)] + [0.5 + 0.5j, -0.7, 2.0]


@pytest.mark.parametrize("method", list(C2D))
def test_siso_pid_equals_c2d_of_the_continuous_pid(method) -> None:
    kp, ki, kd, tf = 2.0, 0.7, 0.3, 0.05
    m = loads_model(_pid_file(f"Kp = {kp}\nKi = {ki}\nKd = {kd}\nTf = {tf}", method))
    c = m.controller
    assert c.n_c == 2  # an integrator and one derivative filter: minimal
    ref = control.c2d(_continuous_pid(kp, ki, kd, tf), TS, method=C2D[method])
    for z in POINTS:
        # the controller sees y and the PID the error e = r - y: u/y = -C(z)
        got = _response(c.A, c.B, c.C, c.D, z)[0, 0]
        want = complex(ref(z))
        assert got == pytest.approx(-want, rel=1e-10, abs=1e-12)
    # the setpoint r enters as +e: Er = -Bc, Fr = -Dc
    assert m.reference is None


@pytest.mark.parametrize("method", list(C2D))
def test_filter_coefficient_n_is_one_over_tf(method) -> None:
    a = loads_model(_pid_file("Kp = 1\nKi = 2\nKd = 0.5\nN = 25", method))
    b = loads_model(_pid_file("Kp = 1\nKi = 2\nKd = 0.5\nTf = 0.04", method))
    for z in POINTS:
        ca, cb = a.controller, b.controller
        np.testing.assert_allclose(
            _response(ca.A, ca.B, ca.C, ca.D, z), _response(cb.A, cb.B, cb.C, cb.D, z), rtol=1e-12
        )


@pytest.mark.parametrize("method", list(C2D))
def test_matrix_pid_equals_c2d_entry_by_entry(method) -> None:
    """A 2x2 matrix PID with a derivative filter per error channel: each entry of the
    discrete transfer matrix is c2d of the entry's continuous PID."""
    rng = np.random.default_rng(7)
    Kp, Ki, Kd = rng.normal(size=(3, 2, 2))
    tf = [0.05, 0.1]

    def mat(M: np.ndarray) -> str:
        return (
            "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in M) + "]"
        )

    text = _pid_file(f"Kp = {mat(Kp)}\nKi = {mat(Ki)}\nKd = {mat(Kd)}\nTf = {tf}", method)
    c = loads_model(text).controller
    # rank-2 integral gain (2 states) and two filters, each of rank 1 (one column each)
    assert c.n_c == 4
    for z in POINTS:
        got = _response(c.A, c.B, c.C, c.D, z)
        for i in range(2):
            for j in range(2):
                ref = control.c2d(
                    _continuous_pid(Kp[i, j], Ki[i, j], Kd[i, j], tf[j]), TS, method=C2D[method]
                )
                assert got[i, j] == pytest.approx(-complex(ref(z)), rel=1e-9, abs=1e-12)


def test_matrix_pid_of_low_rank_is_minimal() -> None:
    """One actuator, two sensors, one Tf: the integral and the derivative each need one
    state, not two (the realization is minimal)."""
    text = _pid_file(
        "Kp = [[1.0, 0.5]]\nKi = [[0.2, 0.4]]\nKd = [[0.1, -0.3]]\nTf = 0.05", "tustin"
    )
    c = loads_model(text).controller
    assert c.n_c == 2
    ctrb = np.hstack([c.B, c.A @ c.B])
    obsv = np.vstack([c.C, c.C @ c.A])
    assert np.linalg.matrix_rank(ctrb) == 2 and np.linalg.matrix_rank(obsv) == 2


def test_per_channel_gains_are_diagonal() -> None:
    text = _pid_file("Kp = [1.0, 2.0]\nKi = [0.5, 0.25]\nKd = [0.0, 0.1]\nTf = 0.05", "tustin")
    c = loads_model(text).controller
    assert c.n_c == 3  # two integrators, one filter (channel 0 has no derivative)
    for z in POINTS:
        H = _response(c.A, c.B, c.C, c.D, z)
        assert abs(H[0, 1]) < 1e-14 and abs(H[1, 0]) < 1e-14
        for j, (kp, ki, kd) in enumerate(((1.0, 0.5, 0.0), (2.0, 0.25, 0.1))):
            ref = control.c2d(_continuous_pid(kp, ki, kd, 0.05), TS, method="tustin")
            assert H[j, j] == pytest.approx(-complex(ref(z)), rel=1e-10)


def _simulate(c, e: np.ndarray) -> np.ndarray:
    """u(k) of the controller for the error e (y = -e, no setpoint)."""
    x = np.zeros(c.n_c)
    out = []
    for ek in e:
        y = np.array([-ek])
        out.append(float((c.C @ x + c.D @ y)[0]))
        x = c.A @ x + c.B @ y
    return np.array(out)


def test_difference_equations_written_out() -> None:
    """The textbook difference equations of each discretisation, independent of c2d,
    including the unfiltered backward-Euler derivative (c2d cannot discretise it)."""
    kp, ki, kd, tf = 1.5, 0.8, 0.2, 0.1
    e = np.random.default_rng(1).normal(size=60)
    # backward Euler, no filter: u = Kp e(k) + Ki Ts sum_{j<=k} e(j) + Kd (e(k) - e(k-1))/Ts
    c = loads_model(_pid_file(f"Kp = {kp}\nKi = {ki}\nKd = {kd}", "backward-euler")).controller
    prev = np.concatenate([[0.0], e[:-1]])
    want = kp * e + ki * TS * np.cumsum(e) + kd * (e - prev) / TS
    np.testing.assert_allclose(_simulate(c, e), want, rtol=1e-12, atol=1e-12)
    # forward Euler, filtered: I(k) = Ts sum_{j<k} e(j); s/(Tf s + 1) as a low-pass state
    # w (Tf w' = e - w) and d = (e - w)/Tf, each derivative a forward difference
    c = loads_model(
        _pid_file(f"Kp = {kp}\nKi = {ki}\nKd = {kd}\nTf = {tf}", "forward-euler")
    ).controller
    integ, w, want = 0.0, 0.0, []
    for ek in e:
        want.append(kp * ek + ki * integ + kd * (ek - w) / tf)
        integ += TS * ek
        w += TS * (ek - w) / tf
    np.testing.assert_allclose(_simulate(c, e), want, rtol=1e-12, atol=1e-12)
    # Tustin integrator: I(k) = I(k-1) + Ts (e(k) + e(k-1)) / 2
    c = loads_model(_pid_file(f"Kp = {kp}\nKi = {ki}", "tustin")).controller
    integ, last, want = 0.0, 0.0, []
    for ek in e:
        integ += TS * (ek + last) / 2.0
        last = ek
        want.append(kp * ek + ki * integ)
    np.testing.assert_allclose(_simulate(c, e), want, rtol=1e-12, atol=1e-12)


def test_a_pid_model_round_trips_as_its_state_space_form() -> None:
    plant = "[plant]\nA = [[0.9]]\nB = [[0.1]]\nC = [[1.0]]\nSigma_w = 0.01\nSigma_v = 0.01\n"
    text = _pid_file(
        "Kp = 2\nKi = 0.5\nKd = 0.1\nTf = 0.05",
        "tustin",
        "[controller]\ny_offset = [1.0]\n[reference]\nSigma = 0.01\nSigma0 = 1.0\n",
        plant,
    )
    m = loads_model(text)
    assert m.controller.y_offset is not None and m.reference is not None
    np.testing.assert_array_equal(m.reference.E, -m.controller.B)
    np.testing.assert_array_equal(m.reference.F, -m.controller.D)
    again = loads_model(dumps_model(m))
    assert same_model(m, again)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (_pid_file("Kp = 1\nKd = 0.1", "forward-euler"), "pid.Tf"),
        (_pid_file("Kp = 1", "tustin"), "pid.Ki"),
        (_pid_file("Kp = 1\nKi = 1\nTf = 0.1\nN = 10", "tustin"), "pid.N"),
        (_pid_file("Kp = 1\nKi = 1", "zoh"), "pid.discretisation"),
        (_pid_file("Kp = 1\nKi = 1\nKy = 2", "tustin"), "pid.Ky"),
        (_pid_file("Kp = 1\nKi = 1", "tustin", "[controller]\nA = 1\n"), "controller.A"),
        (_pid_file("Kp = 1\nKi = 1", "tustin", "[reference]\nE = 1\n"), "reference.E"),
        (_pid_file("Kp = [[1, 2]]\nKi = [[1, 2, 3]]", "tustin"), "pid.Ki"),
        (_pid_file("Kp = 1\nKi = 1\nTf = -0.1", "tustin"), "pid.Tf"),
        ('sample_time = 0.1\n[pid]\nKp = 1\nKi = 1\ndiscretization = "tustin"\n', "pid."),
    ],
)
def test_malformed_pid_is_one_message_naming_the_key(text, key) -> None:
    with pytest.raises(ModelError) as info:
        loads_model(text)
    assert str(info.value).startswith(key), str(info.value)


def test_pid_gains_against_the_plant() -> None:
    plant = (
        "[plant]\nA = [[0.9, 0], [0, 0.8]]\nB = [[0.1], [0.2]]\nC = [[1.0, 0]]\n"
        "Sigma_w = [[0.01, 0], [0, 0.01]]\nSigma_v = 0.01\n"
    )
    m = loads_model(_pid_file("Kp = 1\nKi = 0.5", "backward-euler", plant=plant))
    assert m.controller.n_y == 1 and m.controller.n_u == 1
    with pytest.raises(ModelError, match=r"^pid.Kp: the gains are 1x2"):
        loads_model(_pid_file("Kp = [[1, 2]]\nKi = [[1, 1]]", "tustin", plant=plant))
