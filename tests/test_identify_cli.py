"""``confaudit identify LOG -o MODEL.toml`` as a user runs it.

References: the bundled K_S model the logs were recorded from (its matrices must come
back to 1e-8 relative), the plant of the model file given to ``--plant`` (bit for bit),
and the verdict of ``theory.analyse`` on the bundled model.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from confaudit.cli import main
from confaudit.maths.theory import analyse
from confaudit.model.file import load_model, loads_model, save_model
from confaudit.model.records import Model
from confaudit.workflows.record import record


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory, model_ks: Model) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("identify")
    record(model_ks, d / "ks.mcap", steps=400, seed=4)
    record(model_ks, d / "short.mcap", steps=8, seed=4)
    offset = Model(
        model_ks.sample_time,
        replace(model_ks.controller, y_offset=np.array([3.0, -1.0])),
        model_ks.plant,
        "K_S, offset",
    )
    record(offset, d / "offset.mcap", steps=400, seed=4)
    slow = Model(1.0, model_ks.controller, model_ks.plant, "K_S at 1 s")
    save_model(slow, d / "ks-1s.toml")
    (d / "no-plant.toml").write_text(
        "sample_time = 0.5\n[controller]\nA = [[0.5]]\nB = [[1.0, 1.0]]\n"
    )
    return {"dir": d}


def test_identifies_the_recorded_controller(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str], model_ks: Model
) -> None:
    out = logs["dir"] / "id.toml"
    status, stdout, err = run(["identify", str(logs["dir"] / "ks.mcap"), "-o", str(out)], capsys)
    assert (status, err) == (0, "")
    lines = stdout.splitlines()
    assert lines[0] == f"identified the controller from {logs['dir'] / 'ks.mcap'}: 399 sample pairs"
    assert lines[1] == "  y_offset [0.0, 0.0] (none)"
    assert (
        lines[2].startswith("  state equation relative residual") and "output equation" in lines[3]
    )
    assert "rho(Ac)" in lines[5] and "(stable)" in lines[5]
    assert lines[-1] == f"wrote {out} (controller only)"
    text = out.read_text()
    header = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert (
        header[0]
        == "# Identified by confaudit identify from ks.mcap (400 samples, Ts = 0.5 s from metadata)."
    )
    assert "y_offset: none known, zero used." in header[-2]
    assert header[-1].startswith("# simulation fit of u from y: 100.0 %, 100.0 % over the whole")
    m = loads_model(text)
    c, k = m.controller, model_ks.controller
    assert m.plant is None and m.sample_time == 0.5 and c.y_offset is None
    assert c.C is not None and c.D is not None and k.C is not None and k.D is not None
    assert _rel(c.A, k.A) < 1e-8 and _rel(c.B, k.B) < 1e-8
    assert _rel(np.hstack([c.C, c.D]), np.hstack([k.C, k.D])) < 1e-8
    # residuals printed are those of the fit: at rounding level for a simulated controller
    res = float(lines[2].split()[-1])
    assert res < 1e-12
    rho = float(lines[5].split()[1])
    assert rho == pytest.approx(analyse(model_ks).controller_spectral_radius, rel=1e-5)


def test_merges_with_a_plant(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str], model_ks: Model
) -> None:
    out = logs["dir"] / "merged.toml"
    status, stdout, err = run(
        ["identify", str(logs["dir"] / "ks.mcap"), "-o", str(out), "--plant", "three-tank-KS.toml"],
        capsys,
    )
    assert (status, err) == (0, "")
    assert stdout.splitlines()[-1] == f"wrote {out} (plant of three-tank-KS.toml)"
    m = load_model(out)
    assert m.plant is not None and model_ks.plant is not None
    for key in ("A", "B", "C", "Sigma_w", "Sigma_v"):
        np.testing.assert_array_equal(getattr(m.plant, key), getattr(model_ks.plant, key))
    assert (
        m.name == "three-tank, stable controller K_S, with the controller identified from ks.mcap"
    )
    want, got = analyse(model_ks), analyse(m)
    assert got.verdict == want.verdict and got.leak_time == want.leak_time
    assert got.prior_trace == pytest.approx(want.prior_trace, rel=1e-7)


def test_json_output(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str], model_ks: Model
) -> None:
    out = logs["dir"] / "j.toml"
    status, stdout, err = run(
        ["identify", str(logs["dir"] / "ks.mcap"), "-o", str(out), "--json"], capsys
    )
    assert (status, err) == (0, "")
    doc = json.loads(stdout)
    assert doc["rows_used"] == 399 and doc["samples"] == 400 and doc["output"] == str(out)
    assert doc["residual_state"] < 1e-12 and doc["residual_output"] < 1e-12
    assert doc["condition_number"] > 1
    assert _rel(np.array(doc["Ac"]), model_ks.controller.A) < 1e-8
    assert doc["controller_spectral_radius"] == pytest.approx(
        float(np.max(np.abs(np.linalg.eigvals(model_ks.controller.A)))), rel=1e-6
    )


def test_operating_point_sources(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    log = str(logs["dir"] / "offset.mcap")
    out = str(logs["dir"] / "o.toml")
    status, stdout, _ = run(["identify", log, "-o", out, "--force"], capsys)
    assert status == 0 and "y_offset [3.0, -1.0] (model.toml attachment)" in stdout
    assert load_model(out).controller.y_offset.tolist() == [3.0, -1.0]
    status, stdout, _ = run(
        ["identify", log, "-o", out, "--force", "--estimate-offset", "--json"], capsys
    )
    doc = json.loads(stdout)
    assert status == 0 and doc["y_offset_source"] == "estimated"
    np.testing.assert_allclose(doc["y_offset"], [3.0, -1.0], rtol=1e-9)
    status, stdout, _ = run(["identify", log, "-o", out, "--force", "--y-offset", "2.5"], capsys)
    assert status == 0 and "y_offset [2.5, 2.5] (given)" in stdout
    # the wrong operating point shows in the fit: an intercept the model cannot absorb
    assert float(stdout.splitlines()[2].split()[-1]) > 1e-6
    assert "note: the fit is not exact" in stdout


REFUSALS = [
    ("too-few", ["short.mcap"], r"too few usable samples: 7 consecutive pairs"),
    (
        "plant-needs-plant",
        ["ks.mcap", "--plant", "{d}/no-plant.toml"],
        r"--plant: .*no-plant.toml: merging needs a model file with a \[plant\] table",
    ),
    (
        "plant-sample-time",
        ["ks.mcap", "--plant", "{d}/ks-1s.toml"],
        r"sample_time 1.0 differs from the log's 0.5",
    ),
    (
        "both-offsets",
        ["ks.mcap", "--y-offset", "1", "--estimate-offset"],
        r"not allowed with argument",
    ),
    (
        "offset-count",
        ["ks.mcap", "--y-offset", "1,2,3"],
        r"--y-offset: 3 values for 2 channels of y",
    ),
    ("not-a-log", ["{d}/no-plant.toml"], r"not an MCAP file"),
]


@pytest.mark.parametrize(("name", "args", "message"), REFUSALS, ids=[r[0] for r in REFUSALS])
def test_refusals_are_one_line(
    logs: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    name: str,
    args: list[str],
    message: str,
) -> None:
    import re

    d = logs["dir"]
    argv = [a.format(d=d) for a in args]
    argv[0] = argv[0] if argv[0].startswith(str(d)) else str(d / argv[0])
    out = d / f"refused-{name}.toml"
    status, _, err = run(["identify", *argv, "-o", str(out)], capsys)
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert re.search(message, err), err
    assert not out.exists()


def test_refuses_logs_without_what_it_needs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(8)
    n = 200
    y = rng.normal(size=(n, 2))
    np.savez(tmp_path / "flat.npz", y=np.full((n, 2), 20.0), xc=np.zeros((n, 3)), yonly=y)
    for flags, log in ((["--y", "yonly"], "y.mcap"), (["--y", "y", "--xc", "xc"], "flat.mcap")):
        status, _, err = run(
            [
                "import",
                str(tmp_path / "flat.npz"),
                "-o",
                str(tmp_path / log),
                *flags,
                "--sample-time",
                "1",
            ],
            capsys,
        )
        assert (status, err) == (0, "")
    status, _, err = run(
        ["identify", str(tmp_path / "y.mcap"), "-o", str(tmp_path / "m.toml")], capsys
    )
    assert status == 2 and "the log has no controller state" in err
    status, _, err = run(
        [
            "identify",
            str(tmp_path / "flat.mcap"),
            "-o",
            str(tmp_path / "m.toml"),
            "--y-offset",
            "20",
        ],
        capsys,
    )
    assert (
        status == 2
        and "the data do not determine the controller" in err
        and "rank-deficient" in err
    )
    # a log with y and xc but no u cannot give C and D for a merge with a plant
    xc = np.zeros((n, 3))
    A = np.diag([0.5, 0.2, -0.3])
    B = rng.normal(size=(3, 2))
    for k in range(n - 1):
        xc[k + 1] = A @ xc[k] + B @ y[k]
    np.savez(tmp_path / "noisy.npz", y=y, xc=xc)
    run(
        [
            "import",
            str(tmp_path / "noisy.npz"),
            "-o",
            str(tmp_path / "n.mcap"),
            "--y",
            "y",
            "--xc",
            "xc",
            "--sample-time",
            "0.5",
        ],
        capsys,
    )
    status, _, err = run(
        [
            "identify",
            str(tmp_path / "n.mcap"),
            "-o",
            str(tmp_path / "m.toml"),
            "--plant",
            "three-tank-KS.toml",
        ],
        capsys,
    )
    assert status == 2 and "merging with a plant needs Cc and Dc" in err
    assert not (tmp_path / "m.toml").exists()
    status, stdout, err = run(
        ["identify", str(tmp_path / "n.mcap"), "-o", str(tmp_path / "m.toml")], capsys
    )
    assert (status, err) == (
        0,
        "",
    ) and "output equation: not identified (the log has no u)" in stdout
    m = load_model(tmp_path / "m.toml")
    assert (
        m.controller.C is None
        and _rel(m.controller.A, A) < 1e-10
        and _rel(m.controller.B, B) < 1e-10
    )


def test_existing_model_is_kept_without_force(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = logs["dir"] / "kept.toml"
    out.write_text("precious")
    status, _, err = run(["identify", str(logs["dir"] / "ks.mcap"), "-o", str(out)], capsys)
    assert status == 2 and "exists already" in err and out.read_text() == "precious"
