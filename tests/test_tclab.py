"""The real TCLab log (``sample_logs/tclab/data``): import, identify, audit, mid-run listener.

The commands are taken from ``sample_logs/tclab/README.md`` itself and run as written, from
a directory laid out like the repository root, on the real file committed in the
repository; the committed model and audit JSON must be what they give, and the numbers the
README quotes must be what the audit's own error traces show. Independent references:
``scipy.io.loadmat`` for the samples, a plain numpy loop for ``Ac^k e(0)``, and
``||Ac^k||`` for the theoretical bound.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import shlex
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io
from mcap.reader import make_reader

from confaudit.cli import main
from confaudit.logs.read import read_log
from confaudit.maths.theory import replica_leak_time
from confaudit.model.file import load_model
from confaudit.workflows.audit_file import Selection, audit_file, load_audit_model

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs" / "tclab"
README = SAMPLES / "README.md"
MAT = "DataOfTCLabForDetectorTuning.mat"
#: The data, committed with their licence and attribution (sample_logs/tclab/data/README.md).
DATA = SAMPLES / "data"
#: SHA-256 of the upstream file (the data README and the TCLab README quote it).
MAT_SHA256 = "99a8cfa9ef24365857839c0501cd40a0a527abbae7b7802ea38a73e5576e5ab8"
#: Files the README's commands write; the committed ones are copied in first, so that the
#: commands meet what a clone has (identify must overwrite the committed model).
COMMITTED = ("tclab-controller.toml", "tclab-audit.json", "tclab-audit-start-5000.json")
#: Listener start times (s) of the README's table.
STARTS = (1000, 5000, 10000)
#: Relative error thresholds of the table; 1e-12 is what the README calls rounding level.
THRESHOLDS = (1e-3, 1e-6, 1e-12)


def _readme_commands() -> list[str]:
    block = re.search(r"```\n(confaudit import .*?)```", README.read_text(), re.S)
    assert block is not None, "README has no command block"
    return [line for line in block.group(1).splitlines() if line.startswith("confaudit ")]


def _report_command() -> str:
    """The report command the README's table gives for ``tclab-report.md``."""
    found = re.search(r"`(confaudit audit [^`]* --report [^`]*)`", README.read_text())
    assert found is not None, "README gives no report command"
    return found.group(1)


def test_the_data_are_the_upstream_file_with_licence_and_attribution() -> None:
    mat = DATA / MAT
    assert hashlib.sha256(mat.read_bytes()).hexdigest() == MAT_SHA256
    licence = (DATA / "LICENSE.txt").read_text()
    assert licence.startswith("MIT License") and "Copyright (c) 2022 David Umsonst" in licence
    attribution = " ".join((DATA / "README.md").read_text().split())
    assert (
        MAT_SHA256 in attribution
        and "DavidUmsonst/FiniteSampleGuaranteesForQuantileEstimation" in attribution
    )
    assert "LICENSE.txt" in attribution


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Run the README's commands exactly as written, from a directory laid out like the
    repository root: ``sample_logs/tclab/`` holding the committed files and the data."""
    root = tmp_path_factory.mktemp("root")
    out = root / "sample_logs" / "tclab"
    out.mkdir(parents=True)
    (out / "data").symlink_to(DATA, target_is_directory=True)
    for name in COMMITTED:
        shutil.copy2(SAMPLES / name, out / name)
    with contextlib.chdir(root):
        for line in [*_readme_commands(), _report_command()]:
            assert main(shlex.split(line)[1:]) == 0, line
    return {"dir": out, "mat": DATA / MAT, "log": out / "tclab.mcap"}


@pytest.fixture(scope="module")
def source(made: dict[str, Path]) -> dict[str, Any]:
    d = scipy.io.loadmat(made["mat"])
    return {"y": d["TempMeasured"].T, "xc": d["deltaX_controller"].T, "Tss": float(d["Tss"][0, 0])}


def test_import_keeps_the_samples_and_names_the_source(
    made: dict[str, Path], source: dict[str, Any]
) -> None:
    log = read_log(made["log"])
    assert log.samples == 15381 and log.sample_time == 1.0 and log.u is None
    np.testing.assert_array_equal(log.y, source["y"])
    np.testing.assert_array_equal(log.xc, source["xc"])
    assert log.y_offset is not None and log.y_offset.tolist() == [source["Tss"] - 273.15] * 2
    with open(made["log"], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        (meta,) = list(reader.iter_metadata())
        attachments = list(reader.iter_attachments())
    assert summary is not None
    assert sorted(c.topic for c in summary.channels.values()) == ["/controller/xc", "/plant/y"]
    assert attachments == []  # no model is known for these data
    md = meta.metadata
    assert md["source_file"] == MAT and md["created_by"] == "confaudit import"
    assert md["source_sha256"] == hashlib.sha256(made["mat"].read_bytes()).hexdigest()
    assert md["y_offset"] == "[40.0, 40.0]"


def test_identified_controller_is_stable_and_exact(
    made: dict[str, Path], source: dict[str, Any]
) -> None:
    fresh = load_model(made["dir"] / "tclab-controller.toml")
    committed = load_model(SAMPLES / "tclab-controller.toml")
    for m in (fresh, committed):
        c = m.controller
        assert m.plant is None and m.sample_time == 1.0 and c.C is None
        assert c.y_offset is not None and c.y_offset.tolist() == [40.0, 40.0]
        rho = float(np.max(np.abs(np.linalg.eigvals(c.A))))
        assert round(rho, 3) == 0.948  # the data README's rho(Ac)
    np.testing.assert_allclose(committed.controller.A, fresh.controller.A, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(committed.controller.B, fresh.controller.B, rtol=1e-10, atol=1e-13)
    header = (SAMPLES / "tclab-controller.toml").read_text().splitlines()[:5]
    fresh_header = (made["dir"] / "tclab-controller.toml").read_text().splitlines()[:5]
    assert len(header) == len(fresh_header)
    for committed_line, fresh_line in zip(header, fresh_header, strict=True):
        _same_numbers_in_text(fresh_line, committed_line)
    # independent check: the committed controller replays the logged state from xc(0) = 0
    c = committed.controller
    xh = np.zeros(4)
    worst = 0.0
    for k in range(source["y"].shape[0] - 1):
        xh = c.A @ xh + c.B @ (source["y"][k] - 40.0)
        worst = max(worst, float(np.max(np.abs(xh - source["xc"][k + 1]))))
    assert worst < 1e-11 * np.max(np.abs(source["xc"]))


#: Below this a number is rounding noise: its digits depend on the machine's BLAS/libm.
ROUNDING_LEVEL = 1e-12


_NUMBER = re.compile(r"-?\d+\.\d+(?:e[-+]?\d+)?")


def _same_numbers_in_text(got: str, want: str) -> None:
    """The same text, its decimal numbers to ``rel=1e-9`` (the last digits of a full-precision
    number are the machine's BLAS's) or both at rounding level."""
    assert _NUMBER.sub("#", got) == _NUMBER.sub("#", want), (got, want)
    for g, w in zip(_NUMBER.findall(got), _NUMBER.findall(want), strict=True):
        if abs(float(w)) < ROUNDING_LEVEL:
            assert abs(float(g)) < ROUNDING_LEVEL, (got, want)
        else:
            assert float(g) == pytest.approx(float(w), rel=1e-9), (got, want)


def _quotes_rounding_level(text: str, before: str, value: float) -> None:
    """``text`` quotes, after ``before``, a number at rounding level, as ``value`` is:
    within a factor of 3 of it (the digits of such a number are the machine's, not the
    method's: another BLAS gives others)."""
    m = re.search(re.escape(before) + r" (\d\.\de-\d\d)", text)
    assert m is not None, f"the README quotes no number after {before!r}"
    quoted = float(m.group(1))
    assert quoted < ROUNDING_LEVEL and value < ROUNDING_LEVEL, (before, quoted, value)
    assert quoted / 3 <= value <= quoted * 3, (before, quoted, value)


def _same_json(got: Any, want: Any, path: str = "") -> None:
    if isinstance(want, dict):
        assert set(got) == set(want), path
        for k in want:
            _same_json(got[k], want[k], f"{path}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), path
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _same_json(g, w, f"{path}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        if abs(want) < ROUNDING_LEVEL:  # rounding noise: at rounding level too, any digits
            assert abs(got) < ROUNDING_LEVEL, path
        else:
            assert got == pytest.approx(want, rel=1e-6, abs=1e-15), path
    else:
        assert got == want, path


@pytest.mark.parametrize("name", ["tclab-audit.json", "tclab-audit-start-5000.json"])
def test_committed_audits_are_what_the_commands_give(made: dict[str, Path], name: str) -> None:
    want = json.loads((SAMPLES / name).read_text())
    got = json.loads((made["dir"] / name).read_text())
    _same_json(got, want)  # the paths too: the commands ran as written, from the root
    assert want["log"] == "sample_logs/tclab/tclab.mcap"
    assert want["model_source"] == "sample_logs/tclab/tclab-controller.toml"


def test_the_report_command_writes_the_committed_report(made: dict[str, Path]) -> None:
    fresh = (made["dir"] / "tclab-report.md").read_text()
    committed = (SAMPLES / "tclab-report.md").read_text()
    pngs = re.findall(r"\]\((tclab-report-[a-z]+\.png)\)", committed)
    assert sorted(pngs) == ["tclab-report-measurements.png", "tclab-report-replica.png"]
    assert re.findall(r"\]\((tclab-report-[a-z]+\.png)\)", fresh) == pngs
    for png in pngs:
        assert (made["dir"] / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (SAMPLES / png).is_file()

    # every line but those quoting errors at rounding level (their last digits are noise)
    def stable(text: str) -> list[str]:
        return [line for line in text.splitlines() if not re.search(r"e-1[0-9]", line)]

    assert stable(fresh) == stable(committed)


def test_replica_leaks_to_rounding_level(made: dict[str, Path]) -> None:
    doc = json.loads((made["dir"] / "tclab-audit.json").read_text())
    assert doc["verdict"] == "leaks" and doc["perfectly_estimable"] is True
    assert doc["model_matches_log"] is True and doc["consistency"]["statistic"] < 1e-13
    assert list(doc["estimators"]) == ["replica"]  # no plant model: the replica only
    assert doc["estimators"]["replica"]["relative_final_error"] < 1e-13
    mid = json.loads((made["dir"] / "tclab-audit-start-5000.json").read_text())
    # the estimators restart at the window start: a new grid from t = 5000 s
    assert (mid["t0_ns"], mid["samples"]) == (5000 * 10**9, 15381 - 5000)
    assert (
        mid["verdict"] == "leaks" and mid["estimators"]["replica"]["relative_final_error"] < 1e-13
    )


def _relative_error(made: dict[str, Path], start: float | None) -> tuple[np.ndarray, Any]:
    model = load_audit_model(made["dir"] / "tclab-controller.toml")
    result = audit_file(
        made["log"], model=model, selection=Selection(start=start), keep_traces=True
    )
    err = result.estimators["replica"].error
    assert err is not None and result.log.xc is not None
    return err, result


def _settled(rel: np.ndarray, threshold: float) -> int:
    """First k from which rel <= threshold for the rest of the log."""
    above = np.flatnonzero(~(rel <= threshold))
    return int(above[-1]) + 1 if above.size else 0


def test_listener_from_the_start_is_exact(made: dict[str, Path]) -> None:
    err, result = _relative_error(made, None)
    xc = np.asarray(result.log.xc)
    assert np.all(xc[0] == 0.0) and np.all(err[0] == 0.0)  # xc(0) = xc^(0) = 0
    rel = np.linalg.norm(err[1:], axis=1) / np.linalg.norm(xc[1:], axis=1)
    assert rel.max() < 1e-12
    text = README.read_text()
    _quotes_rounding_level(
        text, "largest relative error over the 15,380 later samples is", float(rel.max())
    )
    _quotes_rounding_level(text, "median", float(np.median(rel)))


def _table_rows(made: dict[str, Path]) -> list[str]:
    model = load_audit_model(made["dir"] / "tclab-controller.toml")[0]
    Ac = model.controller.A
    rows = []
    for start in STARTS:
        err, result = _relative_error(made, start)
        xc = np.asarray(result.log.xc)
        assert result.log.t0_ns == start * 10**9
        # the listener starts from xc^ = 0, so its first error is the whole state
        np.testing.assert_array_equal(err[0], xc[0])
        # reference: e(k) = Ac^k e(0), by a plain loop
        ref = np.empty_like(err)
        e = xc[0].copy()
        norms = np.empty(len(err))
        M = np.eye(4)
        for k in range(len(err)):
            ref[k] = e
            norms[k] = np.linalg.norm(M, 2)
            e = Ac @ e
            M = Ac @ M
        scale = np.linalg.norm(xc, axis=1)
        assert np.all(np.linalg.norm(err - ref, axis=1) <= 1e-12 * scale.max())
        rel = np.linalg.norm(err, axis=1) / scale
        # the bound ||e(k)|| <= ||Ac^k|| ||e(0)|| holds at every sample (up to rounding)
        bound = norms * np.linalg.norm(xc[0]) / scale
        assert np.all(rel <= bound * (1 + 1e-9) + 1e-12)
        # along the slow modes the real xc(T) gets about a seventh of the worst case
        ks = np.arange(50, 138)
        ratio = np.linalg.norm(ref[ks], axis=1) / (norms[ks] * np.linalg.norm(xc[0]))
        assert np.all((ratio > 1 / 8) & (ratio < 1 / 7)), ratio
        cells = " | ".join(str(_settled(rel, t)) for t in THRESHOLDS)
        rows.append(f"| {start} s | {cells} |")
    theory = " | ".join(str(replica_leak_time(Ac, t**2, 10**5)) for t in THRESHOLDS)
    rows.append(f"| bound: first k with ‖Ac^k‖₂ ≤ threshold | {theory} |")
    return rows


def test_mid_run_listener_catches_up_as_the_readme_says(made: dict[str, Path]) -> None:
    text = README.read_text()
    for row in _table_rows(made):
        assert row in text, f"README lacks the row {row!r}"


def test_the_other_numbers_of_the_readme(made: dict[str, Path], source: dict[str, Any]) -> None:
    from confaudit.maths.identify import identify_controller

    text = " ".join(README.read_text().split())
    ident = identify_controller(source["y"], source["xc"], y_offset=np.full(2, 40.0))
    _quotes_rounding_level(text, "relative residual of", ident.residual_state)
    assert f"condition number of the regression is {ident.condition_number:.0f}" in text
    eig = sorted(np.abs(np.linalg.eigvals(ident.Ac)), reverse=True)
    assert np.all(np.isreal(np.linalg.eigvals(ident.Ac)))
    assert (
        f"eigenvalues of Ac are {eig[0]:.4f}, {eig[1]:.4f}, {eig[2]:.4f} and {eig[3]:.4f}" in text
    )
    est = identify_controller(source["y"], source["xc"])
    assert np.max(np.abs(est.y_offset - 40.0)) < 2e-13 and "finds 40 to within 2e-13" in text
    slow = ", ".join(f"{np.log(t) / np.log(eig[0]):.0f}" for t in THRESHOLDS[:2])
    assert f"gives {slow} and {np.log(THRESHOLDS[2]) / np.log(eig[0]):.0f}" in text
    assert f"ln 7 / ln(1/0.948) ≈ {np.log(7) / -np.log(0.948):.0f}" in text
    doc = json.loads((made["dir"] / "tclab-audit.json").read_text())
    _quotes_rounding_level(
        text, "last 10 % of the log is", doc["estimators"]["replica"]["relative_final_error"]
    )
    _quotes_rounding_level(text, "holds to", doc["consistency"]["statistic"])
    assert f"`leak_time` of {doc['leak_time']} samples" in text
    mid = json.loads((made["dir"] / "tclab-audit-start-5000.json").read_text())
    _quotes_rounding_level(
        text, "final relative error of", mid["estimators"]["replica"]["relative_final_error"]
    )
    assert hashlib.sha256(made["mat"].read_bytes()).hexdigest() in text
