"""The Python API (``confaudit.check``, ``audit_log``, ``audit_arrays``, ...): the same results
as the command line, and arrays audited exactly as the same data written to an MCAP log."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import confaudit
from confaudit.cli import main
from confaudit.errors import ArrayError, LogError, ModelError, OutputError, RecordError
from confaudit.logs.logdata import LogData
from confaudit.logs.read import read_log
from confaudit.logs.write import write_arrays
from confaudit.model.file import bundled_model_path, same_model

#: A short recursion: the verdicts of the bundled models are settled long before.
H = 20_000
#: Keys of the audit JSON that say where the data came from, not what they hold (the log's
#: path, the model's source); ``damage.chunks_total`` counts MCAP chunks, and arrays have none.
#: Provenance: which file, which model file, and where the sample time was read from (the
#: arrays come with theirs as an argument, a log states it in its metadata).
SOURCE_KEYS = {"log", "model_source", "sample_time_source", "sources"}


def _numbers(doc: dict) -> dict:
    """The audit JSON without the keys naming the source (compared with ``==``: bit for bit)."""
    out = {k: v for k, v in doc.items() if k not in SOURCE_KEYS}
    out["damage"] = {k: v for k, v in doc["damage"].items() if k != "chunks_total"}
    return out


# -- the package's face ---------------------------------------------------------------------


def test_every_name_of_all_resolves_and_is_listed_by_dir() -> None:
    for name in confaudit.__all__:
        assert getattr(confaudit, name) is not None
    assert set(confaudit.__all__) <= set(dir(confaudit))
    assert confaudit.Model is confaudit.model.records.Model
    assert confaudit.check is confaudit.api.check
    with pytest.raises(AttributeError, match="no attribute 'chek'"):
        _ = confaudit.chek  # type: ignore[attr-defined]


@pytest.mark.slow
def test_import_confaudit_stays_cheap() -> None:
    """The command line imports the package at every start: the API must load on use only."""
    heavy = ("numpy", "scipy", "numba", "mcap", "matplotlib", "cvxpy", "confaudit.api")
    probe = (
        "import sys, confaudit\n"
        f"print(' '.join(m for m in {heavy!r} if m in sys.modules))\n"
        "assert 'check' in dir(confaudit)\n"
        "confaudit.check\n"
        "print('api' if 'confaudit.api' in sys.modules else '')\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    before, after = out.stdout.split("\n")[:2]
    assert before == ""
    assert after == "api"


# -- models and verdicts --------------------------------------------------------------------


def test_load_model_by_name_or_path() -> None:
    by_name = confaudit.load_model("three-tank-KU")
    by_path = confaudit.load_model(bundled_model_path("three-tank-KU.toml"))
    assert same_model(by_name, by_path)
    with pytest.raises(ModelError, match="not found"):
        confaudit.load_model("no-such-model.toml")


@pytest.mark.parametrize("name", ["three-tank-KS.toml", "three-tank-KU.toml", "three-tank-KI.toml"])
def test_check_gives_what_the_cli_prints(name, capsys) -> None:
    assert main(["check", name, "--json", "--horizon", str(H)]) == 0
    cli = json.loads(capsys.readouterr().out)
    model = confaudit.load_model(name)
    path = str(bundled_model_path(name))
    # the command line names the model beside the verdict keys
    assert {
        "model": model.name,
        "model_file": path,
        **confaudit.check(name, horizon=H).to_json(),
    } == cli


def test_check_options_reach_the_verdict_and_are_checked() -> None:
    model = confaudit.load_model("three-tank-KS")
    loose = confaudit.check(model, horizon=H)
    tight = confaudit.check(model, epsilon=1e-12, horizon=H)
    assert tight.to_json()["epsilon"] == 1e-12
    assert tight.leak_time is not None and loose.leak_time is not None
    assert tight.leak_time > loose.leak_time
    bad: list[dict] = [
        {"epsilon": 0.0},
        {"epsilon": 1.0},
        {"min_residual": float("nan")},
        {"unit_circle_tol": 0.5},
        {"horizon": 0},
        {"horizon": 2.5},
        {"backend": "fortran"},
    ]
    for kwargs in bad:
        key = next(iter(kwargs))
        with pytest.raises(ModelError, match=key):
            confaudit.check(model, **kwargs)
    with pytest.raises(ModelError, match="model: expected a Model"):
        confaudit.check(42)  # type: ignore[arg-type]


# -- arrays against logs --------------------------------------------------------------------


def _gappy(y: np.ndarray) -> np.ndarray:
    """``y`` with missing samples: a run of NaN rows, a lone NaN entry, an infinity."""
    y = np.array(y)
    y[100:110] = np.nan
    y[400, 1] = np.nan
    y[777, 0] = np.inf
    return y


@pytest.mark.parametrize(
    ("which", "encoding", "signals"),
    [
        ("KS", "protobuf", ("xc", "u")),
        ("KU", "ros2", ("xc", "u")),
        ("KU", "protobuf", ("u",)),  # no state: the actuator channel shows the error
        ("KI", "protobuf", ()),
    ],
)
def test_arrays_audit_to_the_same_numbers_as_their_mcap_log(
    which, encoding, signals, tmp_path
) -> None:
    model = confaudit.load_model(f"three-tank-{which}")
    run = confaudit.simulate(model, 3000, seed=11)
    data = {"y": _gappy(run.y), "xc": run.xc, "u": run.u}
    given = {k: data[k] for k in ("y", *signals)}
    path = tmp_path / "log.mcap"
    with open(path, "wb") as fh:
        write_arrays(fh, given, sample_time=model.sample_time, model=model, encoding=encoding)

    from_arrays = confaudit.audit_arrays(
        given["y"], model, xc=given.get("xc"), u=given.get("u"), horizon=H
    )
    from_log = confaudit.audit_log(path, model, horizon=H)
    a, b = from_arrays.to_json(), from_log.to_json()
    assert _numbers(a) == _numbers(b)
    assert (a["log"], a["model_source"]) == ("<arrays>", "in-memory model")
    assert b["log"] == str(path)
    assert a["damage"]["chunks_total"] is None
    assert b["damage"]["chunks_total"] >= 1
    # the gaps were seen as gaps, the same way on both paths
    assert a["missing_samples"] == 12
    assert a["damage"]["missing_ranges"] == [[100, 110], [400, 401], [777, 778]]
    # and the arrays behind the numbers are the same bits
    assert from_arrays.estimators.keys() == from_log.estimators.keys()
    for name, fa in from_arrays.estimators.items():
        fb = from_log.estimators[name]
        assert np.array_equal(fa.trace.xc_hat, fb.trace.xc_hat, equal_nan=True)
        for x, y in ((fa.error, fb.error), (fa.actuator_error, fb.actuator_error)):
            assert (x is None) == (y is None)
            if x is not None:
                assert np.array_equal(x, y, equal_nan=True)
    assert np.array_equal(from_arrays.log.y, from_log.log.y, equal_nan=True)


def test_a_recorded_log_audits_as_its_simulation(tmp_path) -> None:
    """``record`` and ``simulate`` with one seed are one run: same samples, same audit."""
    model = confaudit.load_model("three-tank-KU")
    path = tmp_path / "ku.mcap"
    written = confaudit.record(model, path, 2500, seed=3, encoding="ros2")
    assert written.samples == 2500
    run = confaudit.simulate(model, 2500, seed=3)
    log = read_log(path)
    assert np.array_equal(log.y, run.y) and np.array_equal(log.xc, run.xc)
    from_log = confaudit.audit_log(path, horizon=H)  # the attached model.toml
    from_arrays = confaudit.audit_arrays(run.y, model, xc=run.xc, u=run.u, horizon=H)
    assert from_log.model_source == "attachment model.toml"
    assert _numbers(from_arrays.to_json()) == _numbers(from_log.to_json())
    with pytest.raises(RecordError, match="encoding"):
        confaudit.record(model, tmp_path / "x.mcap", 10, encoding="xml")  # type: ignore[arg-type]
    with pytest.raises(OutputError):
        confaudit.record(model, path, 10)  # exists, and no force
    assert not (tmp_path / "x.mcap").exists()


def test_audit_log_gives_what_the_cli_writes(tmp_path) -> None:
    model = confaudit.load_model("three-tank-KS")
    path = tmp_path / "ks.mcap"
    confaudit.record(model, path, 1500, seed=2)
    out = tmp_path / "cli.json"
    args = ["audit", str(path), "--json", str(out), "--horizon", str(H)]
    assert main([*args, "--start", "10", "--end", "500", "--estimators", "kalman,replica"]) == 0
    api = confaudit.audit_log(
        path, start=10, end=500, estimators="kalman,replica", horizon=H
    ).to_json()
    assert api == json.loads(out.read_text())
    assert set(api["estimators"]) == {"kalman", "replica"}
    assert api["samples"] == 981  # 10 s .. 500 s at 0.5 s, both ends included


def test_audit_log_selects_topics_and_refuses_bad_estimators(tmp_path) -> None:
    model = confaudit.load_model("three-tank-KU")
    run = confaudit.simulate(model, 800, seed=4)
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as fh:
        write_arrays(fh, {"y": run.y, "xc": run.xc}, sample_time=0.5)
    # our layout's topics, named explicitly as a foreign log's would be
    doc = confaudit.audit_log(
        path,
        "three-tank-KU",
        measurement=["/plant/y"],
        controller_state="/controller/xc",
        horizon=H,
    ).to_json()
    assert doc["has_controller_state"] and not doc["has_actuator"]
    assert doc["model_source"].endswith("three-tank-KU.toml")
    with pytest.raises(ModelError, match="unknown estimator 'kalmann'"):
        confaudit.audit_log(path, model, estimators=["kalmann"])  # type: ignore[list-item]
    with pytest.raises(LogError, match="no model.toml attachment"):
        confaudit.audit_log(path)
    with pytest.raises(LogError, match="/not/here"):
        confaudit.audit_log(path, model, measurement="/not/here")


def test_audit_arrays_refuses_arrays_of_the_wrong_shape() -> None:
    model = confaudit.load_model("three-tank-KS")  # n_y = 2, n_c = 3, n_u = 2
    y = np.zeros((50, 2))
    cases = [
        ({"y": np.zeros((50, 3))}, "y has 3 columns but the model expects 2"),
        ({"y": np.zeros((2, 50))}, "rows are samples"),
        ({"y": y, "xc": np.zeros((50, 2))}, "xc has 2 columns but the model expects 3"),
        ({"y": y, "xc": np.zeros((49, 3))}, "xc has 49 rows but y has 50"),
        ({"y": y, "u": np.zeros((50, 2, 1))}, "u: expected a \\(samples, n\\) array"),
        ({"y": y.astype(complex)}, "real numbers"),
        ({"y": [["a", "b"]]}, "real numbers"),
        ({"y": np.zeros((0, 2))}, "empty"),
        ({"y": np.full((50, 2), np.nan)}, "no usable measurement"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ArrayError, match=message):
            confaudit.audit_arrays(model=model, horizon=H, **kwargs)
    with pytest.raises(ArrayError, match="sample_time"):
        confaudit.audit_arrays(y, model, sample_time=-1.0)
    controller_only = confaudit.Model(model.sample_time, model.controller)
    with pytest.raises(ModelError, match="observer is not possible"):
        confaudit.audit_arrays(y, controller_only, estimators=["observer"], horizon=H)
    assert issubclass(ArrayError, LogError)  # catching LogError catches it too


def test_log_from_arrays_marks_missing_rows_as_a_plain_loop_would() -> None:
    rng = np.random.default_rng(5)
    y = rng.standard_normal((200, 2))
    y[rng.random((200, 2)) < 0.05] = np.nan
    xc = rng.standard_normal((200, 3))
    log = LogData.from_arrays(y, xc, sample_time=0.25, t0_ns=7)
    missing = [k for k in range(200) if not all(np.isfinite(v) for v in y[k])]
    runs: list[list[int]] = []
    for k in missing:
        if runs and runs[-1][1] == k:
            runs[-1][1] = k + 1
        else:
            runs.append([k, k + 1])
    assert log.missing_samples == len(missing) > 0
    assert [list(r) for r in log.damage.missing_ranges] == runs
    assert all(np.isnan(log.y[k]).all() for k in missing)
    ok = [k for k in range(200) if k not in missing]
    assert np.array_equal(log.y[ok], y[ok]) and np.array_equal(log.xc, xc)
    assert not log.y.flags.writeable and not log.damage.damaged
    assert (log.t0_ns, log.sample_time, log.sample_time_source) == (7, 0.25, "argument")
    assert [(s.role, s.topic, s.field) for s in log.sources] == [
        ("measurement", "arrays", "y"),
        ("controller_state", "arrays", "xc"),
    ]
    one = LogData.from_arrays(np.arange(5.0), sample_time=1.0)  # 1-D: one channel
    assert one.y.shape == (5, 1)
    y[0, 0] = 123.0
    assert log.y[0, 0] != 123.0  # a copy, not a view of the caller's array


def test_to_json_is_plain_json() -> None:
    model = confaudit.load_model("three-tank-KU")
    run = confaudit.simulate(model, 600, seed=9)
    doc = confaudit.audit_arrays(run.y, model, xc=run.xc, horizon=H).to_json()
    text = json.dumps(doc, allow_nan=False)  # no NaN, no numpy scalars
    assert json.loads(text) == doc
