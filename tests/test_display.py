"""How results show in a notebook: a short ``repr`` naming the verdict, an HTML display
(through IPython's display formatter when IPython is installed, else ``_repr_html_``
itself) read back with an HTML parser, and the traces as columns held to the arrays they
come from."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import confaudit
from confaudit.errors import MissingDependencyError, OutputError
from confaudit.maths.theory import leak_sentence
from confaudit.model._display import MAX_REPR, text_repr

REPO = Path(__file__).resolve().parents[1]
KS = REPO / "sample_logs" / "three-tank-KS.mcap"
H = 20_000


@pytest.fixture(scope="module")
def ks() -> Any:
    return confaudit.audit_log(KS, end=999.5, horizon=H, keep_traces=True)


@pytest.fixture(scope="module")
def ku(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The unstable controller: confidential, and its replica diverges."""
    path = tmp_path_factory.mktemp("ku") / "ku.mcap"
    confaudit.record(confaudit.load_model("three-tank-KU"), path, 3000, seed=3)
    return confaudit.audit_log(path, horizon=H, keep_traces=True)


def _results(r: Any) -> list[Any]:
    sim = confaudit.simulate(r.model, 2000, seed=1)
    return [r, r.theory, r.model, r.log, r.series, sim, *r.estimators.values()] + [
        f.trace for f in r.estimators.values()
    ]


class _Page(HTMLParser):
    """The text, the tags and the table cells of an HTML fragment; fails on unbalanced tags."""

    def __init__(self) -> None:
        super().__init__()
        self.text: list[str] = []
        self.tags: list[str] = []
        self.cells: list[str] = []
        self.open: list[str] = []
        self._cell = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self.open.append(tag)
        self._cell = tag in ("td", "th")

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)

    def handle_endtag(self, tag: str) -> None:
        assert self.open and self.open.pop() == tag, f"unbalanced </{tag}>"
        self._cell = False

    def handle_data(self, data: str) -> None:
        self.text.append(data)
        if self._cell:
            self.cells.append(data)


def _html(obj: Any) -> str:
    """What a notebook shows as HTML for ``obj``."""
    try:
        from IPython.core.formatters import DisplayFormatter
    except ImportError:
        return str(obj._repr_html_())
    data, _ = DisplayFormatter().format(obj)
    assert data["text/plain"] == repr(obj)
    return str(data["text/html"])


def _page(obj: Any) -> _Page:
    page = _Page()
    page.feed(_html(obj))
    page.close()
    assert not page.open
    return page


@pytest.mark.parametrize("which", ["ks", "ku"])
def test_every_repr_is_short_and_names_the_verdict(which: str, request: Any) -> None:
    r = request.getfixturevalue(which)
    for obj in _results(r):
        text = repr(obj)
        assert len(text) <= MAX_REPR, type(obj).__name__
        assert "\n" in text or len(text) < 200
        assert "<Verdict." not in text and "array(" not in text
    verdict = r.theory.verdict.value
    for obj in (r, r.theory):
        assert repr(obj).splitlines()[0].startswith(f"<{type(obj).__name__}: verdict {verdict}")
    leak = r.theory.leak_time
    assert ("leak time: n/a" if leak is None else f"leak time k = {leak}") in repr(r.theory)
    for name, f in r.estimators.items():
        assert repr(f).startswith(f"<EstimatorFinding: {name}, observed leak time")


def test_a_repr_of_many_rows_is_cut_and_says_so() -> None:
    text = text_repr("X", "head", [(f"row{i}", "v" * 50) for i in range(500)])
    assert len(text) <= MAX_REPR
    assert text.splitlines()[-1].endswith("more>")
    assert text.splitlines()[0] == "<X: head"


@pytest.mark.parametrize("which", ["ks", "ku"])
def test_html_display_has_the_sentence_a_table_and_the_error_plot(which: str, request: Any) -> None:
    r = request.getfixturevalue(which)
    page = _page(r)
    text = "".join(page.text)
    assert leak_sentence(r.theory, r.log.sample_time) in text
    assert page.tags.count("table") == 1 and "tr" in page.tags
    assert "leak time" in page.cells and "residual ratio" in page.cells
    assert page.tags.count("polyline") == len(r.estimators)  # one error line per estimator
    theory = _page(r.theory)
    assert leak_sentence(r.theory, None) in "".join(theory.text)
    assert "svg" in theory.tags
    for f in r.estimators.values():
        assert f.name in "".join(_page(f).text)
    assert "n_c = 3 states" in "".join(_page(r.model).text)


def test_the_plot_leaves_out_what_is_not_finite(ku: Any) -> None:
    """The replica of the unstable controller overflows: the plot holds its finite part."""
    replica = ku.estimators["replica"]
    assert replica.diverged
    page = _page(replica)
    assert "polyline" in page.tags
    svg = _html(replica).split("<svg", 1)[1].lower()
    assert "nan" not in svg and "inf" not in svg


def test_traces_as_columns_are_the_audits_arrays(ks: Any) -> None:
    cols = ks.to_arrays()
    log, kalman = ks.log, ks.estimators["kalman"]
    n = log.samples
    assert np.array_equal(cols["k"], np.arange(n))
    assert np.allclose(cols["t"], np.arange(n) * 0.5, rtol=0, atol=0)
    for j in range(log.n_y):
        assert np.array_equal(cols[f"y[{j}]"], log.y[:, j], equal_nan=True)
    for j in range(3):
        assert np.array_equal(cols[f"kalman.estimate[{j}]"], kalman.trace.xc_hat[:, j])
        # the error is the logged state minus the estimate, computed here independently
        assert np.array_equal(cols[f"kalman.error[{j}]"], log.xc[:, j] - kalman.trace.xc_hat[:, j])
        assert np.array_equal(cols[f"kalman.band[{j}]"], np.sqrt(kalman.trace.sigma_c_diag[:, j]))
    assert all(v.shape == (n,) for v in cols.values())
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(MissingDependencyError, match="to_arrays"):
            ks.to_pandas()
    else:
        frame = ks.to_pandas()
        assert list(frame.columns) == [c for c in cols if c != "k"]
        assert frame.index.name == "k" and len(frame) == n
        assert np.array_equal(frame["kalman.error[1]"].to_numpy(), cols["kalman.error[1]"])


def test_an_audit_without_its_traces_says_how_to_keep_them() -> None:
    r = confaudit.audit_log(KS, end=99.5, horizon=H)
    with pytest.raises(OutputError, match="keep_traces=True"):
        r.to_arrays()
    assert len(repr(r)) <= MAX_REPR and "svg" in _page(r).tags
