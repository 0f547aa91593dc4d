"""Turn the real TCLab setpoint experiment of ``data/tclab_cl_augmented_pca.npz`` into a
confaudit log and the model file of the controller that ran it.

The controller is stated from the experiment's own parameters, as the experiment's script
(``experimental_tools/tclab_cl.py`` upstream) computed it at every sample ``i``::

    zs = T [d(i); r(i)]                       steady-state target, T from (A, B, C, Bd, Cd)
    u(i) = -K (x(i) - zs[:n]) + zs[n:] + u0   LQR gain K from the DARE with (C'Qs C, Rs)
    [x; d](i+1) = Aaug [x; d](i) + Baug (u(i) - u0) + L (y(i) - y0 - Caug [x; d](i))

with ``r = ysp - y0``. Substituting ``u`` gives the linear controller of the model file,
``xc(k+1) = Ac xc + Bc (y - y0) + Er r``, ``u - u0 = Cc xc + Fr r`` (no ``Dc``: ``u(i)`` is
computed before ``y(i)`` is read). The heater clips ``u`` to 0..100 %: there the loop is not
this model, and ``[actuator_limits]`` says so.

The log holds ``/plant/y`` (the two temperatures, degC), ``/plant/u`` (heater minus the
operating point ``u0 = 50 %``) and ``/setpoint`` (``ysp - y0``), one sample per second
(the experiment's ``t``). The archive holds plain arrays and is read with
``allow_pickle=False``: nothing in it is executed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import scipy.linalg
from mcap.writer import Writer

HERE = Path(__file__).resolve().parent
SCHEMA = (
    b'{"type": "object", "properties": {"data": {"type": "array", "items": '
    b'{"type": "number"}}}, "required": ["data"]}'
)


def load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}


def controller(e: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    # the archive's K is upstream's Kalman gain, L here; K below is the LQR gain
    A, B, C, Bd, Cd, L = (e[k] for k in ("A", "B", "C", "Bd", "Cd", "K"))
    n, nd = Bd.shape
    m, p = B.shape[1], C.shape[0]
    Aaug = np.block([[A, Bd], [np.zeros((nd, n)), np.eye(nd)]])
    Baug = np.vstack([B, np.zeros((nd, m))])
    Caug = np.hstack([C, Cd])
    Pi = scipy.linalg.solve_discrete_are(A, B, C.T @ e["Qs"] @ C, e["Rs"], balanced=False)
    K = np.linalg.solve(B.T @ Pi @ B + e["Rs"], B.T @ Pi @ A)
    T = np.linalg.solve(
        np.block([[np.eye(n) - A, -B], [C, np.zeros((p, m))]]),
        np.block([[Bd, np.zeros((n, nd))], [-Cd, np.eye(p)]]),
    )
    G = K @ T[:n] + T[n:]
    Cc = np.hstack([-K, G[:, :nd]])
    Fr = G[:, nd:]
    return {
        "A": Aaug - L @ Caug + Baug @ Cc,
        "B": L,
        "C": Cc,
        "D": np.zeros((m, p)),
        "E": Baug @ Fr,
        "F": Fr,
    }


def _matrix(a: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in a) + "]"


def model_toml(e: dict[str, np.ndarray]) -> str:
    c = controller(e)
    y0 = ", ".join(repr(float(v)) for v in e["y0"].ravel())
    u0 = e["u0"].ravel()
    lines = [
        'name = "TCLab offset-free LQ controller tracking a setpoint (Kuntz and Rawlings)"',
        "sample_time = 1.0",
        "",
        "[controller]",
        *(f"{k} = {_matrix(c[k])}" for k in "ABCD"),
        f"y_offset = [{y0}]",
        "",
        "[reference]",
        f"E = {_matrix(c['E'])}",
        f"F = {_matrix(c['F'])}",
        "",
        "[actuator_limits]",
        f"lower = [{', '.join(repr(float(0.0 - v)) for v in u0)}]",
        f"upper = [{', '.join(repr(float(100.0 - v)) for v in u0)}]",
        "",
    ]
    return "\n".join(lines)


def write_log(e: dict[str, np.ndarray], path: Path) -> int:
    data = {
        "/plant/y": e["y"].T,
        "/plant/u": (e["u"] - e["u0"]).T,
        "/setpoint": (e["ysp"] - e["y0"]).T,
    }
    with path.open("wb") as out:
        w = Writer(out)
        w.start(profile="", library="confaudit sample_logs/tclab-setpoint/make_log.py")
        sid = w.register_schema("confaudit.Vector", "jsonschema", SCHEMA)
        ids = {t: w.register_channel(t, "json", sid) for t in data}
        for k in range(e["y"].shape[1]):
            t = int(e["t"][k]) * 1_000_000_000
            for topic, values in data.items():
                payload = json.dumps({"data": values[k].tolist()}).encode()
                w.add_message(ids[topic], t, payload, t, sequence=k)
        w.finish()  # type: ignore[no-untyped-call]  # mcap ships no annotation here
    return int(e["y"].shape[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=HERE / "tclab-setpoint.mcap")
    ap.add_argument("--model", type=Path, default=HERE / "tclab-setpoint-controller.toml")
    args = ap.parse_args()
    e = load(HERE / "data" / "tclab_cl_augmented_pca.npz")
    args.model.write_text(model_toml(e))
    n = write_log(e, args.log)
    print(f"{args.log.name}: {n} samples; {args.model.name}")


if __name__ == "__main__":
    main()
