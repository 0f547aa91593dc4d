"""``confaudit demo --quick`` end to end: outputs, the paper's numbers, the verdicts."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from confaudit.cli import main
from confaudit.logs.read import read_log
from confaudit.model.file import bundled_model_path, load_model, loads_model, same_model
from confaudit.workflows.audit_file import audit_file

#: The demo end to end (~15 s): part of the whole suite, not of the quick run.
pytestmark = pytest.mark.slow

LOGS = ("ks", "ku", "ki", "ks-defended-0.1", "ks-defended-10")


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("demo") / "demo-out"
    capture = tmp_path_factory.mktemp("stdout") / "stdout.txt"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["demo", "--out", str(out), "--quick"])
    capture.write_text(buf.getvalue())
    assert status == 0
    return out, buf.getvalue()


def _table(text: str) -> dict[str, tuple[str, str, str]]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        if len(cells) == 4 and cells[0] not in ("quantity", "---|---|---|---"):
            rows[cells[0]] = (cells[1], cells[2], cells[3])
    return rows


def test_outputs_exist_and_the_end_says_where(demo: tuple[Path, str]) -> None:
    out, stdout = demo
    for rel in ("demo.md", "demo.html", "paper-comparison.md", "audits/summary.md"):
        assert (out / rel).is_file(), rel
    for n in (2, 3, 4):
        png = (out / "figures" / f"figure{n}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
        assert width >= 800 and height >= 600
        assert f"figures/figure{n}.png" in (out / "demo.md").read_text()
    for name in LOGS:
        assert (out / "logs" / f"{name}.mcap").is_file()
        assert (out / "audits" / f"{name}.json").is_file()
    tail = stdout.splitlines()
    assert any(f"xdg-open {out / 'demo.html'}" in line for line in tail[-10:])
    assert tail[-1].endswith(f"rerun {out / 'audits' / 'ki.rrd'}")
    assert "every number agrees with the paper" in stdout
    # the printed table is the one written
    printed = _table(stdout)
    assert printed == _table((out / "paper-comparison.md").read_text())
    assert all(v[2] == "yes" for v in printed.values()), printed


def test_the_robustness_stage(demo: tuple[Path, str]) -> None:
    out, stdout = demo
    doc = json.loads((out / "robustness" / "robustness.json").read_text())
    names = [m["model"] for m in doc["models"]]
    assert [n.split()[-1] for n in names] == ["K_S", "K_U", "K_I"]
    ks, ku, ki = doc["models"]
    assert ks["estimators"]["kalman"]["tolerance"] == 0.01
    assert ku["estimators"]["kalman"]["tolerance"] is None
    assert ki["estimators"]["kalman"]["tolerance"] == 0.003
    assert ks["identify"]["refused"][0] == doc["draws"]  # 50 samples: too few
    front = (out / "demo.md").read_text()
    assert "figures/robustness.png" in front and "robustness/robustness.html" in front
    assert "| three-tank, stable controller K_S | 0.01 | 0.01 | 0.01 | 200 samples |" in front
    png = (out / "figures" / "robustness.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out / "robustness" / "robustness.html").read_text()
    assert html.count("data:image/png;base64,") == 6
    assert "how much model knowledge" in stdout


def test_beyond_the_paper_is_printed_and_holds(demo: tuple[Path, str]) -> None:
    """The facts beyond the paper (taps, estimates), recomputed by the demo: printed, and
    every one holds."""
    out, stdout = demo
    assert "Beyond the paper" in stdout
    facts = [ln for ln in stdout.splitlines() if ln.startswith(("  ok  ", "  NO  "))]
    assert len(facts) >= 10 and all(ln.startswith("  ok  ") for ln in facts), facts
    assert any("smoother on the sensors alone" in ln and "0.336" in ln for ln in facts)
    md = (out / "demo.md").read_text()
    assert "## Beyond the paper" in md and "figures/beyond-exposure.png" in md
    # the section ends with the fix: the design against the filter, K_U's recording
    assert "### The fix" in md and "the paper's design at the same budget" in md
    assert any("designed against the filter on every sensor + u[1]" in ln for ln in facts)
    assert any("the past vs the present" in ln for ln in facts)
    assert (out / "figures" / "beyond-exposure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("ku-actuator-0", "ks-defended-10-filter-u1"):
        doc = json.loads((out / "beyond" / f"{name}.json").read_text())
        assert doc["verdict_basis"] == "numerical" and doc["access"]["actuators"]
    exposure = json.loads((out / "beyond" / "exposure-KU.json").read_text())
    assert exposure["predictor"]["minimal_leaking"] == [
        {"sensors": [0, 1], "actuators": [0]},
        {"sensors": [0, 1], "actuators": [1]},
    ]


def _independent_spectra() -> dict[str, np.ndarray]:
    """From the model files' raw K and L, discretised by scipy.signal (not confaudit's ZOH)."""
    out = {}
    for which in ("KS", "KU", "KI"):
        doc = tomllib.loads(bundled_model_path(f"three-tank-{which}.toml").read_text())
        p, c = doc["plant"], doc["controller"]
        A, B, *_ = scipy.signal.cont2discrete(
            (np.array(p["A"]), np.array(p["B"]), np.array(p["C"]), np.zeros((2, 2))),
            doc["sample_time"],
            method="zoh",
        )
        C, K, L = np.array(p["C"]), np.array(c["K"]), np.array(c["L"])
        k = which[1]
        out[f"eig(A − B K_{k} − L C)"] = np.linalg.eigvals(A - B @ K - L @ C)
        out[f"eig(A − B K_{k})"] = np.linalg.eigvals(A - B @ K)
        out["eig(A − L C)"] = np.linalg.eigvals(A - L @ C)
    return out


def _numbers(cell: str) -> list[tuple[complex, int]]:
    """``0.4272 ± 0.6456j`` and ``−0.5175`` as complex numbers with their printed decimals
    (a bracketed finer rendering dropped)."""
    text = cell.split(" (")[0].replace("−", "-")
    values: list[tuple[complex, int]] = []
    for part in text.split(", "):
        decimals = len(part.split(" ")[0].split(".")[1]) if "." in part else 0
        if "±" in part:
            re_, im = part.replace("j", "").split(" ± ")
            values += [(complex(float(re_), s * float(im)), decimals) for s in (1, -1)]
        else:
            values.append((complex(float(part)), decimals))
    return values


def test_table_matches_the_paper_to_printed_digits(demo: tuple[Path, str]) -> None:
    rows = _table(demo[1])
    assert rows["ρ(A − B K_S − L C)"][:2] == ("0.4167", "0.4167")
    spectra = _independent_spectra()
    exact = {"eig(A − L C)", "eig(A − B K_S)", "eig(A − B K_U − L C)", "eig(A − B K_I − L C)"}
    exact.add("eig(A − B K_I)")
    rho = np.max(np.abs(spectra.pop("eig(A − B K_S − L C)")))
    assert f"{rho:.4f}" == "0.4167"
    for name, ref in spectra.items():
        paper, ours, agrees = rows[name]
        assert agrees == "yes"
        for (p, decimals), (o, _) in zip(_numbers(paper), _numbers(ours), strict=True):
            unit = 10.0**-decimals
            assert abs(o - p) <= 1.01 * unit  # ours as printed, to a unit of the last digit
            assert np.min(np.abs(ref - o)) <= 0.51 * unit  # and it is the rounded true value
        if name in exact:
            assert ours == paper, name
    # K_U as printed rounds the other way in one place, and the table says so
    assert rows["eig(A − B K_U)"][1].startswith("0.6276, 0.4272 ± 0.6456j (0.62755")


def test_verdicts_of_section_5(demo: tuple[Path, str]) -> None:
    out = demo[0]
    docs = {n: json.loads((out / "audits" / f"{n}.json").read_text()) for n in LOGS}
    assert docs["ks"]["verdict"] == "leaks"
    assert docs["ku"]["verdict"] == "confidential"
    assert docs["ki"]["verdict"] == "leaks-slowly"
    for g in ("0.1", "10"):
        doc = docs[f"ks-defended-{g}"]
        assert doc["verdict"] not in ("leaks", "leaks-slowly")
        assert doc["perfectly_estimable"] is False
    assert docs["ki"]["samples"] == 20_000 and docs["ks"]["samples"] == 2_000
    # the attacker's error on the logs: K_S to rounding, K_I small but not zero, K_U large
    kal = {n: d["estimators"]["kalman"] for n, d in docs.items()}
    assert kal["ks"]["final_error_rms"] < 1e-12
    assert 1e-6 < kal["ki"]["final_error_rms"] < 1e-2
    assert kal["ku"]["relative_final_error"] > 0.1
    # bigger budget, bigger error (the paper's Figure 4)
    assert kal["ks-defended-10"]["final_error_rms"] > 5 * kal["ks-defended-0.1"]["final_error_rms"]
    summary = json.loads((out / "audits" / "summary.json").read_text())
    assert [r["verdict"] for r in summary["rows"]][:2] == ["leaks", "leaks-slowly"]
    assert summary["failed"] == 0


def test_each_audit_is_what_audit_gives_and_models_are_attached(demo: tuple[Path, str]) -> None:
    out, _ = demo
    for name in ("ks", "ks-defended-10"):
        doc = json.loads((out / "audits" / f"{name}.json").read_text())
        assert doc == audit_file(out / "logs" / f"{name}.mcap").to_json()
    for g in ("0.1", "10"):
        saved = load_model(out / "models" / f"three-tank-KS-defended-{g}.toml")
        attached = read_log(out / "logs" / f"ks-defended-{g}.mcap").model_toml
        assert attached is not None and same_model(loads_model(attached), saved)
        assert saved.controller.Sigma_nu is not None
        base = load_model(bundled_model_path("three-tank-KS.toml"))
        assert np.array_equal(saved.controller.A, base.controller.A)


def test_reports_and_recordings(demo: tuple[Path, str]) -> None:
    from rerun.chunk import RrdReader

    out, stdout = demo
    for name in LOGS:
        page = (out / "audits" / f"{name}.html").read_text()
        doc = json.loads((out / "audits" / f"{name}.json").read_text())
        assert page.startswith("<!DOCTYPE html>") and doc["verdict"] in page
        assert f"audits/{name}.html" in (out / "demo.md").read_text()
    # the recording is complete (its footer manifest is there) and covers the whole log
    store = RrdReader(out / "audits" / "ki.rrd").store()
    last_k = {}
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        if not chunk.is_static and "k" in batch.schema.names:
            k = batch.column("k").to_numpy()
            last_k[chunk.entity_path] = max(last_k.get(chunk.entity_path, -1), int(k.max()))
    assert last_k["/estimators/kalman/error"] == 20_000 - 1
    assert f"rerun {out / 'audits' / 'ki.rrd'}" in stdout


def test_the_page_links_what_a_browser_opens_and_says_the_headline(
    demo: tuple[Path, str],
) -> None:
    """demo.html: every link resolves from the page's folder (the summary as HTML, the
    recordings by their path there, with the command run there), the headline on it."""
    from html.parser import HTMLParser

    out, _ = demo

    class Links(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.hrefs: list[str] = []
            self.code: list[str] = []
            self.text: list[str] = []
            self._in_code = False

        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            self.hrefs += [v for k, v in attrs if k in ("href", "src") and v]
            self._in_code = tag == "code"

        def handle_endtag(self, tag: str) -> None:
            self._in_code = False

        def handle_data(self, data: str) -> None:
            self.text.append(data)
            if self._in_code:
                self.code.append(data)

    page = Links()
    page.feed((out / "demo.html").read_text())
    assert "audits/summary.html" in page.hrefs and "audits/summary.md" not in page.hrefs
    for href in page.hrefs:
        assert not Path(href).is_absolute(), href
        assert (out / href).is_file(), href
    rrds = sorted(h for h in page.hrefs if h.endswith(".rrd"))
    assert rrds == sorted(f"audits/{p.name}" for p in (out / "audits").glob("*.rrd")) != []
    commands = [c for c in page.code if c.startswith("rerun ")]
    assert sorted(c.removeprefix("rerun ") for c in commands) == rrds
    assert "Every number agrees with the paper." in "".join(page.text)
    md = (out / "demo.md").read_text()
    assert "**Every number agrees with the paper.**" in md
    assert "(audits/summary.html)" in md and "`rerun audits/ki.rrd`" in md
