"""The estimator registry: an estimator added from here is replayed, reported and recorded.

The estimator registered is the attacker that knows nothing: ``xc^(k) = 0``, the prior mean
of the controller state (a stationary loop has ``E xc = 0``). Its error is the logged ``xc``
itself, so what the audit, the report and the ``.rrd`` say of it is known independently of
the replay. The source check at the end holds every other module to the registry: no
estimator name is written out as a literal outside it.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from confaudit._validate import BoolArray
from confaudit.audit.core import AuditOptions, AuditResult
from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import EstimatorOptions, EstimatorSpec
from confaudit.maths.estimators.replay import parse_estimators, run_estimators
from confaudit.maths.estimators.steppers import BlockOutputs, Stepper
from confaudit.maths.estimators.traces import EstimatorTrace, ReplicaTrace
from confaudit.maths.findings import tail_slice
from confaudit.maths.theory import TheoryOptions
from confaudit.model.records import Model
from confaudit.outputs.report import plots
from confaudit.outputs.report.document import write_report
from confaudit.outputs.rrd.write import write_rrd
from confaudit.workflows.audit_file import audit_file
from test_rrd import read_back

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "confaudit"
KS = REPO / "sample_logs" / "three-tank-KS.mcap"
FAST = AuditOptions(theory=TheoryOptions(horizon=20_000))
NAME = "prior_mean"
DESCRIPTION = "the prior mean x̂c(k) = 0 (an attacker that knows nothing)"


class PriorMean:
    """``xc^(k) = 0`` for every ``k``: a :class:`Stepper` that is not a predictor."""

    name = NAME
    predictor = False
    delay = 0

    def __init__(self, n_c: int) -> None:
        self.n_c, self.k = n_c, 0

    def step(
        self,
        y: np.ndarray,
        missing: BoolArray,
        *,
        reuse: bool = False,
        u: np.ndarray | None = None,
        last: bool = False,
    ) -> BlockOutputs:
        k0, self.k = self.k, self.k + y.shape[0]
        return BlockOutputs(k0, np.zeros((y.shape[0], self.n_c)))


def _stepper(model: Model, cl: ClosedLoop | None, backend: str, opt: EstimatorOptions) -> Stepper:
    return PriorMean(model.controller.n_c)


def _trace(stepper: Stepper, o: BlockOutputs, miss: BoolArray) -> EstimatorTrace:
    return ReplicaTrace(xc_hat=o.xc_hat, missing=miss, diverged_at=None)


SPEC = EstimatorSpec(
    name=NAME,
    summary="the prior mean of the controller state, zero: what an attacker knows without data",
    description=DESCRIPTION,
    needs_plant=False,
    why_not=lambda model, cl: None,
    stepper=_stepper,
    trace=_trace,
)


@pytest.fixture
def prior_mean() -> Iterator[EstimatorSpec]:
    with registry.registered(SPEC) as spec:
        yield spec
    assert NAME not in registry.names()


@pytest.fixture
def audited(prior_mean: EstimatorSpec) -> AuditResult:
    return audit_file(KS, options=FAST, keep_traces=True)


def _tail_rms(xc: np.ndarray, tail_fraction: float) -> float:
    """``sqrt(mean ||xc - 0||^2)`` over the tail (docs/json.md's ``final_error_rms``)."""
    tail = xc[tail_slice(xc.shape[0], tail_fraction)]
    return float(np.sqrt(np.mean(np.sum(tail**2, axis=1))))


def test_registered_estimator_is_replayed(prior_mean: EstimatorSpec, audited: AuditResult) -> None:
    assert registry.names() == (*registry.BUNDLED, NAME)
    f = audited.estimators[NAME]
    assert list(audited.estimators) == list(registry.names())
    assert f.trace is not None and f.error is not None
    assert audited.log.xc is not None
    np.testing.assert_array_equal(f.trace.xc_hat, 0.0)
    # the error of the zero estimate is the logged state itself
    np.testing.assert_array_equal(f.error, audited.log.xc)
    # the bundled estimators' numbers do not move when one is added
    alone = audit_file(KS, options=FAST)
    for name in registry.BUNDLED:
        assert audited.estimators[name].to_json() == alone.estimators[name].to_json()


def test_registered_estimator_is_in_the_audit_json(
    prior_mean: EstimatorSpec, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "audit.json"
    assert main(["audit", str(KS), "--json", str(out), "--horizon", "20000"]) == 0
    doc = json.loads(out.read_text())
    assert list(doc["estimators"]) == list(registry.names())
    mine, replica = doc["estimators"][NAME], doc["estimators"][registry.REPLICA]
    assert set(mine) == set(replica)  # an estimator of xc alone has the replica's keys
    xc = audit_file(KS, options=FAST, keep_traces=True).log.xc
    assert xc is not None
    rms = mine["final_error_rms"]
    assert rms == pytest.approx(_tail_rms(np.asarray(xc), FAST.tail_fraction), rel=1e-12)
    # and it is one of the names the command line takes
    assert main(["audit", str(KS), "--estimators", NAME, "--json", str(out), "--force"]) == 0
    assert list(json.loads(out.read_text())["estimators"]) == [NAME]


def test_registered_estimator_is_in_the_report(audited: AuditResult, tmp_path: Path) -> None:
    md = tmp_path / "ks.md"
    files = write_report(audited, md)
    assert md.with_name(f"ks-{NAME}.png") in files
    text = md.read_text()
    assert f"{NAME}: {DESCRIPTION}" in text or DESCRIPTION in text
    assert f"ks-{NAME}.png" in text
    html = tmp_path / "ks.html"
    write_report(audited, html)
    assert NAME in html.read_text()
    assert plots.describe(audited, NAME) == DESCRIPTION


def test_registered_estimator_is_recorded(
    audited: AuditResult, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
        monkeypatch.setenv(var, str(tmp_path / "home"))
    path = tmp_path / "ks.rrd"
    write_rrd(audited, path)
    entities, _ = read_back(path)
    n = audited.log.samples
    assert audited.log.xc is not None
    estimate = entities[f"/estimators/{NAME}/estimate"].latest_at(n)
    np.testing.assert_array_equal(estimate, 0.0)
    error = entities[f"/estimators/{NAME}/error"].latest_at(n)
    np.testing.assert_array_equal(error, audited.log.xc)


def test_run_estimators_takes_it(prior_mean: EstimatorSpec, model_ks: Model) -> None:
    y = np.random.default_rng(5).standard_normal((50, model_ks.controller.n_y))
    out = run_estimators(model_ks, y, [NAME, registry.REPLICA])
    assert list(out) == [registry.REPLICA, NAME]  # report order, that of registration
    np.testing.assert_array_equal(out[NAME].xc_hat, 0.0)
    assert parse_estimators(f"{registry.KALMAN},{NAME}") == (registry.KALMAN, NAME)


def test_unknown_names_are_a_model_error(audited: AuditResult) -> None:
    for bad in ("kalmann", "", 3):
        with pytest.raises(ModelError, match="unknown estimator"):
            registry.get(bad)
    with pytest.raises(ModelError, match="unknown estimator 'smoother'"):
        parse_estimators("kalman,smoother")
    with pytest.raises(ModelError, match="unknown estimator"):
        plots.describe(audited, "smoother")
    with pytest.raises(ModelError, match="unknown estimator"):
        registry.unregister("smoother")


def test_a_name_is_registered_once(prior_mean: EstimatorSpec) -> None:
    with pytest.raises(ValueError, match="registered already"):
        registry.register(SPEC)
    with pytest.raises(ValueError, match="identifier"):
        EstimatorSpec("two words", "", "", False, SPEC.why_not, SPEC.stepper, SPEC.trace)


def test_unregistered_it_is_gone() -> None:
    with registry.registered(SPEC):
        assert NAME in registry.names()
    assert registry.names() == registry.BUNDLED
    with pytest.raises(ModelError, match="unknown estimator"):
        parse_estimators(NAME)


# --- no estimator's name outside the registry ------------------------------------------------


def literal_names(source: str, names: tuple[str, ...]) -> list[int]:
    """Lines of ``source`` with a string constant that is exactly an estimator's name (a
    dict key, a comparison, a default, a tuple entry...; prose in docstrings and messages
    is longer than a name and does not count)."""
    return sorted(
        node.lineno
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names
    )


def test_no_estimator_name_is_written_outside_the_registry() -> None:
    here = SRC / "maths" / "estimators" / "registry.py"
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if path == here:
            continue
        for line in literal_names(path.read_text(), registry.BUNDLED):
            found.append(f"{path.relative_to(SRC)}:{line}")
    assert not found, "estimator names written out (use the registry):\n" + "\n".join(found)
    assert literal_names(here.read_text(), registry.BUNDLED)  # where they are written


@pytest.mark.parametrize(
    ("source", "lines"),
    [
        ('if name == "kalman":\n    pass\n', [1]),
        ('ESTIMATORS = ("kalman", "observer", "replica")\n', [1, 1, 1]),
        ('x = {"replica": 1}\n', [1]),
        ('def f(name="observer"):\n    """kalman."""\n', [1]),
        ('"""The kalman, the observer and the replica."""\nx = f"{a} the kalman"\n', []),
    ],
)
def test_the_source_check_sees_a_literal(source: str, lines: list[int]) -> None:
    assert literal_names(source, registry.BUNDLED) == lines


def test_the_walkthrough_in_develop_md_registers_its_estimator(model_ks: Model) -> None:
    """docs/develop.md's example, run as written: it registers a working estimator."""
    text = (REPO / "docs" / "develop.md").read_text()
    section = text.split("## Adding an estimator", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(code, "docs/develop.md", "exec"), {})
    try:
        assert NAME in registry.names()
        y = np.random.default_rng(6).standard_normal((40, model_ks.controller.n_y))
        np.testing.assert_array_equal(run_estimators(model_ks, y, [NAME])[NAME].xc_hat, 0.0)
    finally:
        registry.unregister(NAME)


@pytest.mark.parametrize(
    "first",
    [
        "confaudit.maths.mismatch",
        "confaudit.maths.robustness",
        "confaudit.maths.estimators.steppers",
        "confaudit.maths.estimators.registry",
    ],
)
def test_the_registry_loads_whatever_is_imported_first(first: str) -> None:
    """The registry sits between the mismatch kernels and the replay: any of them may be
    the first module a program imports (a fresh interpreter each)."""
    code = (
        f"import {first}\nfrom confaudit.maths.estimators import registry\nprint(registry.names())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(registry.BUNDLED)
