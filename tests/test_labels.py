"""Channel names and units: the model file's ``[plant] outputs``/``inputs``, the recorder's
channel metadata, the reader's labels, and the outputs that show them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from confaudit.audit.core import audit
from confaudit.errors import ModelError
from confaudit.logs.read import read_log
from confaudit.model.file import dumps_model, load_model, loads_model
from confaudit.model.records import Model, split_unit
from confaudit.outputs._labels import component_labels
from confaudit.outputs.report.document import verdict_markdown
from confaudit.workflows.record import record

REPO = Path(__file__).resolve().parents[1]
KS = REPO / "src" / "confaudit" / "model" / "bundled" / "three-tank-KS.toml"
NAMES = (
    '[plant]\noutputs = ["tank 2 level [cm]", "tank 3 level [cm]"]\ninputs = ["pump 1", "pump 2"]'
)


def _named() -> Model:
    return loads_model(KS.read_text().replace("[plant]", NAMES, 1))


def test_model_file_names_round_trip() -> None:
    m = _named()
    assert m.plant is not None
    assert m.plant.outputs == ("tank 2 level [cm]", "tank 3 level [cm]")
    assert m.plant.inputs == ("pump 1", "pump 2")
    again = loads_model(dumps_model(m))
    assert again.plant is not None
    assert (again.plant.outputs, again.plant.inputs) == (m.plant.outputs, m.plant.inputs)
    assert split_unit("h1 [cm]") == ("h1 [cm]", "cm") and split_unit("h1") == ("h1", "")
    assert split_unit("T[0]") == ("T[0]", "")  # an index, not a unit


@pytest.mark.parametrize(
    ("line", "pattern"),
    [
        ('outputs = ["only one"]', "has 1 names but there are 2"),
        ("outputs = [1, 2]", "non-empty string"),
        ('outputs = "h1"', "list of 2 strings"),
        ('inputs = ["a", ""]', "non-empty string"),
    ],
)
def test_bad_names_are_refused(line: str, pattern: str) -> None:
    with pytest.raises(ModelError, match=pattern):
        loads_model(KS.read_text().replace("[plant]", f"[plant]\n{line}", 1))


def test_recorder_writes_names_and_units_the_reader_shows_them(tmp_path: Path) -> None:
    path = tmp_path / "named.mcap"
    record(_named(), path, steps=50, seed=1)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    meta = {c.topic: c.metadata for c in summary.channels.values()}
    assert json.loads(meta["/plant/y"]["labels"]) == ["tank 2 level [cm]", "tank 3 level [cm]"]
    assert json.loads(meta["/plant/y"]["units"]) == ["cm", "cm"]
    assert json.loads(meta["/plant/u"]["labels"]) == ["pump 1", "pump 2"]
    assert json.loads(meta["/controller/xc"]["labels"]) == [f"xc[{i}]" for i in range(3)]
    log = read_log(path)
    by_role = {s.role: s for s in log.sources}
    assert by_role["measurement"].labels == ("tank 2 level [cm]", "tank 3 level [cm]")
    assert by_role["measurement"].units == ("cm", "cm")
    assert by_role["actuator"].labels == ("pump 1", "pump 2")
    # the outputs label the measurement with them; numbered defaults are not names
    assert component_labels(log, "measurement") == ["tank 2 level [cm]", "tank 3 level [cm]"]
    assert component_labels(log, "controller_state") is None
    result = audit(log, load_model(KS))
    text = verdict_markdown(result)
    assert "tank 2 level [cm], tank 3 level [cm]" in text
    doc = result.to_json()
    assert doc["sources"][0]["labels"] == ["tank 2 level [cm]", "tank 3 level [cm]"]


def test_unnamed_model_gives_numbered_labels(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    record(load_model(KS), path, steps=20, seed=1)
    log = read_log(path)
    assert log.sources[0].labels == ("y[0]", "y[1]")
    assert log.sources[0].units == ("", "")
    assert np.isfinite(log.y).all()


def test_imported_arrays_names_are_the_labels(tmp_path: Path) -> None:
    from confaudit.workflows.import_ import import_file

    rng = np.random.default_rng(12)
    np.savez(
        tmp_path / "run.npz", level=rng.standard_normal(30), temps=rng.standard_normal((30, 2))
    )
    out = tmp_path / "run.mcap"
    import_file(
        tmp_path / "run.npz", out, selection={"y": ["level"], "xc": ["temps"]}, sample_time=1.0
    )
    log = read_log(out)
    by_role = {s.role: s for s in log.sources}
    assert by_role["measurement"].labels == ("level",)
    assert by_role["controller_state"].labels == ("temps[0]", "temps[1]")
    assert by_role["controller_state"].units == ("", "")
