"""The real TCLab setpoint experiment (``sample_logs/tclab-setpoint``): log, model, audits.

The commands are taken from ``sample_logs/tclab-setpoint/README.md`` itself and run as
written, from a directory laid out like the repository root, on the real file committed in
the repository; the committed model and audit JSON must be what they give, and the numbers
the README quotes must be what they and an independent replay show. Independent
references: the experiment's own update (a Kalman filter with an integrating disturbance,
fed the heater values as applied, with the LQR gain from ``scipy.linalg.solve_discrete_are``),
written here from the upstream script, not from ``make_log.py``. The data are the archive
converted from upstream's file (``data/convert.py``, not run here): read with
``allow_pickle=False``, as every file of the example is.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from confaudit.cli import main
from confaudit.logs.logdata import TopicField
from confaudit.logs.read import read_log
from confaudit.model.file import load_model

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs" / "tclab-setpoint"
README = SAMPLES / "README.md"
DATA = SAMPLES / "data"
ARCHIVE = "tclab_cl_augmented_pca.npz"
#: SHA-256 of the archive, and of the upstream file it was converted from (the data README
#: quotes both).
ARCHIVE_SHA256 = "d7f070b5dc61c1eb7315a0b1cc15d3ed85699d8a44a0f4ab203d5b4efb43f0df"
UPSTREAM_SHA256 = "62ba50d4340f34eb51e347706d7297326d4b6a92aac738ea57b5a89823fc986b"
UPSTREAM_COMMIT = "9f1c939c2efb81bc57c7459404fc04dfcf36b910"
#: The archive's arrays: name, dtype, shape.
ARRAYS = {
    "t": ("int64", (5100,)),
    "y": ("float64", (2, 5100)),
    "u": ("float64", (2, 5100)),
    "ysp": ("float64", (2, 5100)),
    "y0": ("float64", (2, 1)),
    "u0": ("int64", (2, 1)),
    "A": ("float64", (6, 6)),
    "B": ("float64", (6, 2)),
    "C": ("float64", (2, 6)),
    "Bd": ("float64", (6, 2)),
    "Cd": ("float64", (2, 2)),
    "K": ("float64", (8, 2)),
    "Qs": ("float64", (2, 2)),
    "Rs": ("float64", (2, 2)),
}
MODEL = "tclab-setpoint-controller.toml"
AUDITS = {
    "default": "tclab-setpoint-audit.json",
    "segment": "tclab-setpoint-audit-segment.json",
    "whole": "tclab-setpoint-audit-whole-log.json",
}
#: Exit status of each README command, in order (the default audit cannot answer).
EXITS = (0, 0, 6, 0, 0)


def _readme_commands() -> list[str]:
    block = re.search(r"```\n(python .*?)```", README.read_text(), re.S)
    assert block is not None, "README has no command block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def _readme() -> str:
    return " ".join(README.read_text().split())


@pytest.fixture(scope="module")
def experiment() -> dict[str, np.ndarray]:
    with np.load(DATA / ARCHIVE, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Run the README's commands exactly as written, from a directory laid out like the
    repository root: ``sample_logs/tclab-setpoint/`` holding the committed files."""
    root = tmp_path_factory.mktemp("root")
    out = root / "sample_logs" / "tclab-setpoint"
    out.mkdir(parents=True)
    (out / "data").symlink_to(DATA, target_is_directory=True)
    for name in ("make_log.py", MODEL, *AUDITS.values()):
        shutil.copy2(SAMPLES / name, out / name)
    printed = []
    with contextlib.chdir(root):
        for line, expected in zip(_readme_commands(), EXITS, strict=True):
            words = shlex.split(line)
            if words[0] == "python":
                done = subprocess.run(
                    [sys.executable, *words[1:]], capture_output=True, text=True, check=False
                )
                assert done.returncode == expected, done.stderr
                printed.append(done.stdout)
                continue
            assert words[0] == "confaudit", line
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                status = main(words[1:])
            assert status == expected, line
            printed.append(buf.getvalue())
    return {"dir": out, "printed": printed}


def _json(path: Path) -> dict[str, Any]:
    return dict(json.loads(path.read_text()))


def test_the_data_are_the_converted_archive_with_licence_and_attribution(
    experiment: dict[str, np.ndarray],
) -> None:
    data = (DATA / ARCHIVE).read_bytes()
    assert hashlib.sha256(data).hexdigest() == ARCHIVE_SHA256 and len(data) == 289466
    assert {k: (str(v.dtype), v.shape) for k, v in experiment.items()} == ARRAYS
    np.testing.assert_array_equal(experiment["t"], np.arange(5100))
    assert sorted(p.name for p in DATA.iterdir() if p.name != "__pycache__") == sorted(
        ["LICENSE", "README.md", "convert.py", ARCHIVE]
    )
    licence = (DATA / "LICENSE").read_text()
    assert licence.startswith("MIT License") and "Copyright (c) 2024 sjkuntz" in licence
    attribution = " ".join((DATA / "README.md").read_text().split())
    for quoted in (ARCHIVE_SHA256, UPSTREAM_SHA256, UPSTREAM_COMMIT, "rawlings-group/mlid_2024"):
        assert quoted in attribution, quoted
    assert "[`LICENSE`](LICENSE)" in attribution and "289,466 bytes" in attribution


def test_the_log_holds_the_samples_as_logged(
    made: dict[str, Any], experiment: dict[str, np.ndarray]
) -> None:
    log = read_log(made["dir"] / "tclab-setpoint.mcap")
    assert log.samples == 5100 and log.sample_time == 1.0 and log.xc is None
    np.testing.assert_array_equal(log.y, experiment["y"].T)
    assert log.u is not None
    np.testing.assert_array_equal(log.u, (experiment["u"] - experiment["u0"]).T)
    setpoint = read_log(made["dir"] / "tclab-setpoint.mcap", measurement=[TopicField("/setpoint")])
    np.testing.assert_array_equal(setpoint.y, (experiment["ysp"] - experiment["y0"]).T)


def _experiment_replay(e: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The upstream script's loop, fed the logged y, setpoint and the heater values as
    applied; returns the heater values it asks for and its design matrices (the archive's
    ``K`` is the Kalman gain, ``L`` here)."""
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
    y0, u0 = e["y0"][:, 0], e["u0"][:, 0]
    xaug = np.zeros(n + nd)
    asked = np.empty_like(e["u"])
    for i in range(e["u"].shape[1]):
        zs = T @ np.append(xaug[n:], e["ysp"][:, i] - y0)
        asked[:, i] = -K @ (xaug[:n] - zs[:n]) + zs[n:] + u0
        innovation = e["y"][:, i] - y0 - Caug @ xaug
        xaug = Aaug @ xaug + Baug @ (e["u"][:, i] - u0) + L @ innovation
    return asked, {"Aaug": Aaug, "Baug": Baug, "Caug": Caug, "L": L, "K": K, "T": T}


def test_the_stated_controller_is_the_one_that_ran(
    made: dict[str, Any], experiment: dict[str, np.ndarray]
) -> None:
    asked, design = _experiment_replay(experiment)
    u = experiment["u"]
    saturated = np.any((u <= 0.0) | (u >= 100.0), axis=0)
    error = np.abs(asked - u)
    # logged to three decimals: the README's 5.0e-4 at every unsaturated sample
    assert int(saturated.sum()) == 75 and int((~saturated).sum()) == 5025
    assert float(error[:, ~saturated].max()) == pytest.approx(5.0e-4, abs=0.05e-4)
    assert round(float(error.max()), 1) == 8.2
    # the model file's linear controller is the filter with u substituted
    n = design["K"].shape[1]
    for model in (load_model(made["dir"] / MODEL), load_model(SAMPLES / MODEL)):
        c, ref = model.controller, model.reference
        assert model.plant is None and model.sample_time == 1.0 and ref is not None
        assert c.C is not None and c.D is not None and not np.any(c.D)
        Cc, Fr = c.C, ref.F
        np.testing.assert_allclose(
            c.A,
            design["Aaug"] - design["L"] @ design["Caug"] + design["Baug"] @ Cc,
            atol=1e-12,
        )
        np.testing.assert_allclose(c.B, design["L"], atol=1e-15)
        np.testing.assert_allclose(ref.E, design["Baug"] @ Fr, atol=1e-12)
        gain = design["K"] @ design["T"][:n] + design["T"][n:]
        np.testing.assert_allclose(Cc[:, :n], -design["K"], atol=1e-12)
        np.testing.assert_allclose(np.hstack([Cc[:, n:], Fr]), gain, atol=1e-12)
        assert c.y_offset is not None and c.y_offset.tolist() == [54.736, 47.904]
        moduli = np.sort(np.abs(np.linalg.eigvals(c.A)))
        np.testing.assert_allclose(moduli[-2:], 1.0, atol=1e-9)  # two unit modes
        assert moduli[0] > 0.30 and moduli[-3] < 0.97
    fresh, committed = load_model(made["dir"] / MODEL), load_model(SAMPLES / MODEL)
    for key in ("A", "B", "C"):
        np.testing.assert_allclose(
            getattr(fresh.controller, key), getattr(committed.controller, key), atol=1e-13
        )


def test_check_says_leaks_slowly(made: dict[str, Any]) -> None:
    assert "LEAKS SLOWLY" in made["printed"][1] and "Proposition 3" in made["printed"][1]


def _same(fresh: Any, committed: Any, where: str) -> None:
    """Equal at every depth: the same keys, lists, strings and integers; floats to 1e-9."""
    assert type(fresh) is type(committed), where
    if isinstance(fresh, dict):
        assert fresh.keys() == committed.keys(), where
        for key in fresh:
            _same(fresh[key], committed[key], f"{where}.{key}")
    elif isinstance(fresh, list):
        assert len(fresh) == len(committed), where
        for i, (a, b) in enumerate(zip(fresh, committed, strict=True)):
            _same(a, b, f"{where}[{i}]")
    elif isinstance(fresh, float):
        assert fresh == pytest.approx(committed, rel=1e-9, abs=1e-12), where
    else:
        assert fresh == committed, where


def test_audits_are_the_committed_ones(made: dict[str, Any]) -> None:
    for name in AUDITS.values():
        _same(_json(made["dir"] / name), _json(SAMPLES / name), name)


def test_default_audit_cannot_answer(made: dict[str, Any]) -> None:
    doc = _json(SAMPLES / AUDITS["default"])
    seg = doc["segments"]
    assert doc["verdict"] == "cannot-answer" and not seg["can_answer"]
    assert seg["excluded_samples"] == {"inactive": 0, "saturated": 75, "constant": 0}
    longest = max(s["stop"] - s["start"] for s in seg["active"])
    assert longest == 1199 and len(seg["active"]) == 8
    starts = sorted({s["start"] for s in seg["excluded"]})
    assert starts == [306, 900, 2100, 2700, 3300, 3900, 4500]
    assert "1199 of 5100" in made["printed"][2] and "2550" in made["printed"][2]
    text = _readme()
    assert "1,199 samples" in text and "2,550 samples" in text
    assert "300, 900, 2100, 2700, 3300, 3900 and 4500 s" in text


def test_segment_audit_replica_keeps_its_initial_error() -> None:
    doc = _json(SAMPLES / AUDITS["segment"])
    replay = doc["consistency"]["actuator_replay"]
    assert doc["verdict"] == "leaks-slowly" and doc["samples"] == 1199
    assert doc["segments"]["audited"]["start"] == 901 and doc["segments"]["audited"]["stop"] == 2100
    assert doc["model_matches_log"] is None and replay["passed"] is None
    assert round(replay["relative_error"], 2) == 1.29 and replay["samples"] == 120
    assert [round(f, 1) for f in replay["fit_percent"]] == [-58.5, -73.7]
    text = _readme()
    assert "901 s to 2099 s" in text and "relative error 1.29" in text
    assert "fit −58.5 % and −73.7 %" in text


def test_whole_log_audit_replica_is_nearly_exact() -> None:
    doc = _json(SAMPLES / AUDITS["whole"])
    replay = doc["consistency"]["actuator_replay"]
    assert doc["verdict"] == "leaks-slowly" and doc["samples"] == 5100
    assert round(replay["relative_error"], 4) == 0.0064 and replay["samples"] == 510
    assert [round(f, 1) for f in replay["fit_percent"]] == [96.4, 89.9]
    text = _readme()
    assert "relative error 0.0064 over the last 510 samples" in text
    assert "fit 96.4 % and 89.9 %" in text
