"""``confaudit import``: array files in, logs of our layout out.

Checked against independent references: the logs are read back with the ``mcap``
library's own reader and protobuf decoder, the source hash with ``hashlib``; the round
trip compares with the audit of the log ``record`` wrote; malformed files each get their
message; hypothesis drives the csv/npz parsers.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import re
import struct
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from confaudit.cli import main
from confaudit.errors import ImportDataError
from confaudit.logs.arrayfiles import parse_array_bytes
from confaudit.logs.read import read_log
from confaudit.model.file import load_model, save_model
from confaudit.model.records import Model
from confaudit.workflows.audit_file import audit_file, load_audit_model
from confaudit.workflows.identify_log import identify_log
from confaudit.workflows.import_ import parse_start_time, select_signals
from confaudit.workflows.record import record

Y0 = (1.5, -2.0)


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def _messages(path: Path) -> dict[str, list[tuple[int, int, list[float]]]]:
    """Every message by topic, decoded by mcap_protobuf (the reference decoder)."""
    out: dict[str, list[tuple[int, int, list[float]]]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.sequence, list(proto.data))
            )
    return out


def _metadata(path: Path) -> dict[str, str]:
    with open(path, "rb") as fh:
        (meta,) = list(make_reader(fh).iter_metadata())
    assert meta.name == "confaudit"
    return dict(meta.metadata)


# -- a recorded loop, exported and imported back ----------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, model_ks: Model) -> dict[str, Path]:
    """K_S with an operating point, recorded; its model with and without the offset."""
    d = tmp_path_factory.mktemp("loop")
    with_offset = Model(
        model_ks.sample_time,
        replace(model_ks.controller, y_offset=np.array(Y0)),
        model_ks.plant,
        "K_S around an operating point",
    )
    save_model(with_offset, d / "ks-offset.toml")
    save_model(replace(with_offset, controller=model_ks.controller), d / "ks-no-offset.toml")
    record(with_offset, d / "original.mcap", steps=1200, seed=11)
    log = read_log(d / "original.mcap")
    assert log.xc is not None and log.u is not None
    x = np.array([m[2] for m in _messages(d / "original.mcap")["/plant/x"]])
    # mixed orientations, as files in the wild have them
    np.savez(d / "loop.npz", y=log.y.T, xc=log.xc, u=log.u.T, x=x)
    cols = {"t": np.arange(log.samples) * 0.5}
    for name, a in (("y", log.y), ("u", log.u), ("x", x), ("xc", log.xc)):
        for j in range(a.shape[1]):
            cols[f"{name}{j + 1}"] = a[:, j]
    lines = [",".join(cols)] + [
        ",".join(repr(float(v)) for v in row) for row in zip(*cols.values(), strict=True)
    ]
    (d / "loop.csv").write_text("\n".join(lines) + "\n")
    return {"dir": d, "original": d / "original.mcap"}


def _import_npz(recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], out: Path) -> str:
    src = recorded["dir"] / "loop.npz"
    args = ["import", str(src), "-o", str(out), "--y", "y", "--xc", "xc", "--u", "u", "--x", "x"]
    status, stdout, err = run([*args, "--sample-time", "0.5", "--y-offset", "1.5,-2.0"], capsys)
    assert (status, err) == (0, "")
    return stdout


def _import_csv(recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], out: Path) -> str:
    src = recorded["dir"] / "loop.csv"
    roles = ["--y", "y1,y2", "--xc", "xc1,xc2,xc3", "--u", "u1,u2", "--x", "x1,x2,x3"]
    status, stdout, err = run(
        [
            "import",
            str(src),
            "-o",
            str(out),
            *roles,
            "--sample-time",
            "0.5",
            "--y-offset",
            "1.5,-2",
        ],
        capsys,
    )
    assert (status, err) == (0, "")
    return stdout


def test_import_says_how_each_array_was_read(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = _import_npz(recorded, capsys, tmp_path / "npz.mcap").splitlines()
    assert out[:4] == [
        "y  <- y: 2 x 1200 (channels x samples), 2 channels",
        "xc <- xc: 1200 x 3 (samples x channels), 3 channels",
        "u  <- u: 2 x 1200 (channels x samples), 2 channels",
        "x  <- x: 1200 x 3 (samples x channels), 3 channels",
    ]
    assert out[4].startswith(f"wrote {tmp_path / 'npz.mcap'}: 1200 samples at Ts = 0.5 s, 4800 ")
    sha = hashlib.sha256((recorded["dir"] / "loop.npz").read_bytes()).hexdigest()
    assert out[5] == f"source loop.npz sha256 {sha}"
    out = _import_csv(recorded, capsys, tmp_path / "csv.mcap").splitlines()
    assert out[0] == "y  <- y1: 1200 (column), 1 channel"
    assert out[1] == "y  <- y2: 1200 (column), 1 channel"


def test_imported_log_has_our_layout_and_names_its_source(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    log = tmp_path / "npz.mcap"
    _import_npz(recorded, capsys, log)
    original, imported = _messages(recorded["original"]), _messages(log)
    assert original == imported  # same topics, times, sequences and values, bit for bit
    md = _metadata(log)
    assert md["created_by"] == "confaudit import"
    assert md["source_file"] == "loop.npz"
    assert (
        md["source_sha256"]
        == hashlib.sha256((recorded["dir"] / "loop.npz").read_bytes()).hexdigest()
    )
    assert json.loads(md["y_offset"]) == list(Y0)
    assert (md["samples"], md["steps"], md["sample_time"], md["t0_ns"]) == (
        "1200",
        "1200",
        "0.5",
        "0",
    )
    assert "seed" not in md and "model_sha256" not in md  # nothing simulated, no model known
    with open(log, "rb") as fh:
        assert list(make_reader(fh).iter_attachments()) == []
    assert read_log(log).y_offset.tolist() == list(Y0)


@pytest.mark.parametrize("fmt", ["npz", "csv"])
def test_round_trip_audits_to_the_same_verdict_and_errors(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path, fmt: str
) -> None:
    log = tmp_path / f"{fmt}.mcap"
    (_import_npz if fmt == "npz" else _import_csv)(recorded, capsys, log)
    with_offset = load_audit_model(recorded["dir"] / "ks-offset.toml")
    want = audit_file(recorded["original"], model=with_offset).to_json()
    # the model without an operating point takes the one stored in the imported log
    for model in (with_offset, load_audit_model(recorded["dir"] / "ks-no-offset.toml")):
        got = audit_file(log, model=model).to_json()
        for key in ("verdict", "leak_time", "samples", "missing_samples", "model_matches_log"):
            assert got[key] == want[key], key
        assert got["estimators"] == want["estimators"]  # same numbers, bit for bit
        assert got["consistency"] == want["consistency"]
    assert want["verdict"] == "leaks"
    status, _, err = run(
        ["audit", str(log), "--model", str(recorded["dir"] / "ks-offset.toml")], capsys
    )
    assert (status, err) == (0, "")


@pytest.mark.parametrize("fmt", ["npz", "csv"])
def test_round_trip_identification_recovers_the_controller(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path, fmt: str
) -> None:
    log = tmp_path / f"{fmt}.mcap"
    (_import_npz if fmt == "npz" else _import_csv)(recorded, capsys, log)
    found = identify_log(log)
    assert found.offset_source == "log metadata"
    c = load_model(recorded["dir"] / "ks-offset.toml").controller
    r = found.result
    assert c.C is not None and c.D is not None and r.Cc is not None and r.Dc is not None
    for got, want in ((r.Ac, c.A), (r.Bc, c.B)):
        assert np.linalg.norm(got - want) <= 1e-8 * np.linalg.norm(want)
    # D_c = 0 for the observer-based K_S: judge C_c and D_c together, relative to [C_c D_c]
    CD, CD_hat = np.hstack([c.C, c.D]), np.hstack([r.Cc, r.Dc])
    assert np.linalg.norm(CD_hat - CD) <= 1e-8 * np.linalg.norm(CD)
    np.testing.assert_array_equal(r.y_offset, Y0)


# -- gaps, times, models ------------------------------------------------------------------------


def test_non_finite_entries_are_kept_as_gaps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(5)
    y, xc = rng.normal(size=(2, 300)), rng.normal(size=(300, 3))
    y[0, [4, 9]] = np.nan
    y[1, 100] = np.inf
    xc[200, 1] = -np.inf
    np.savez(tmp_path / "gaps.npz", y=y, xc=xc)
    out = tmp_path / "gaps.mcap"
    status, stdout, err = run(
        [
            "import",
            str(tmp_path / "gaps.npz"),
            "-o",
            str(out),
            "--y",
            "y",
            "--xc",
            "xc",
            "--sample-time",
            "0.1",
        ],
        capsys,
    )
    assert (status, err) == (0, "")
    assert "y     3 samples with non-finite values, kept as gaps (NaN)" in stdout
    assert "xc    1 samples with non-finite values, kept as gaps (NaN)" in stdout
    log = read_log(out)
    assert log.missing_samples == 3
    assert [list(r) for r in log.damage.missing_ranges] == [[4, 5], [9, 10], [100, 101]]
    assert log.xc is not None and np.isnan(log.xc[200]).all() and np.isfinite(log.xc[199]).all()
    np.testing.assert_array_equal(log.y[5], y[:, 5])
    status, _, err = run(
        [
            "import",
            str(tmp_path / "gaps.npz"),
            "-o",
            str(tmp_path / "j.mcap"),
            "--y",
            "y",
            "--sample-time",
            "0.1",
            "--encoding",
            "json",
        ],
        capsys,
    )
    assert status == 2
    assert "json cannot carry the 3 gaps" in err
    assert not (tmp_path / "j.mcap").exists()


def test_start_time_and_attached_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], recorded: dict[str, Path]
) -> None:
    assert parse_start_time("2024-05-01T12:00:00.5Z") == 1_714_564_800_500_000_000
    assert parse_start_time("2024-05-01T14:00:00.5+02:00") == 1_714_564_800_500_000_000
    assert parse_start_time("2024-05-01T12:00:00.5") == 1_714_564_800_500_000_000  # UTC if naive
    assert parse_start_time("1714564800500000000") == 1_714_564_800_500_000_000
    ref = int(dt.datetime(2024, 5, 1, 12, tzinfo=dt.UTC).timestamp()) * 10**9
    assert parse_start_time("2024-05-01T12:00:00Z") == ref
    out = tmp_path / "attached.mcap"
    model = recorded["dir"] / "ks-offset.toml"
    args = ["import", str(recorded["dir"] / "loop.npz"), "-o", str(out), "--y", "y", "--xc", "xc"]
    status, stdout, err = run(
        [*args, "--model", str(model), "--start-time", "2024-05-01T12:00:00Z"], capsys
    )
    assert (status, err) == (0, "")
    assert (
        "Ts = 0.5 s" in stdout and "model attached" in stdout and "y_offset [1.5, -2.0]" in stdout
    )
    log = read_log(out)
    assert log.t0_ns == ref and log.sample_time == 0.5 and log.u is None
    md = _metadata(out)
    with open(out, "rb") as fh:
        (att,) = list(make_reader(fh).iter_attachments())
    assert md["model_sha256"] == hashlib.sha256(att.data).hexdigest()
    result = audit_file(out)  # the attachment is the model
    assert result.model_source == "attachment model.toml" and result.theory.verdict == "leaks"


# -- malformed input: one clear line each -------------------------------------------------------


def _v73_mat() -> bytes:
    """A MATLAB v7.3 file's first bytes: 116-byte text, subsystem offset, version 0x0200 'IM',
    then the HDF5 superblock at offset 512 (as MATLAB writes them)."""
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    head = text.ljust(116, b" ") + b"\x00" * 8 + struct.pack("<H", 0x0200) + b"IM"
    return head.ljust(512, b"\x00") + b"\x89HDF\r\n\x1a\n" + b"\x00" * 200


def _npz_bytes(**arrays: object) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def _pickled_npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, y=np.array([{"a": 1}, None], dtype=object))  # numpy pickles object arrays
    return buf.getvalue()


def _mat_bytes(**arrays: object) -> bytes:
    buf = io.BytesIO()
    scipy.io.savemat(buf, arrays)
    return buf.getvalue()


GOOD_CSV = "t,a,b\n0,1.0,2.0\n1,1.5,2.5\n2,1.25,2.75\n"
MALFORMED: list[tuple[str, str, bytes | str, list[str], str]] = [
    (
        "missing-name",
        "d.npz",
        _npz_bytes(temp=np.zeros((2, 5)), xc=np.zeros((5, 1))),
        ["--y", "T"],
        r"no array named 'T' \(the file has: temp, xc\)",
    ),
    (
        "missing-column",
        "d.csv",
        GOOD_CSV,
        ["--y", "a,c"],
        r"no column named 'c' \(the file has: t, a, b\)",
    ),
    (
        "different-lengths",
        "d.npz",
        _npz_bytes(y=np.zeros((2, 50)), xc=np.zeros((4, 49))),
        ["--y", "y", "--xc", "xc"],
        r"different lengths .*y y \(2 x 50\), xc xc \(4 x 49\)",
    ),
    (
        "non-numeric-array",
        "d.npz",
        _npz_bytes(y=np.array(["1.0", "2.0", "3.0"])),
        ["--y", "y"],
        r"array 'y' is not numeric \(dtype <U3\)",
    ),
    (
        "non-numeric-cell",
        "d.csv",
        "a,b\n1,2\n3,x7\n",
        ["--y", "a"],
        r"line 3, column 'b': 'x7' is not a number",
    ),
    ("complex", "d.npz", _npz_bytes(y=np.ones(5) * 1j), ["--y", "y"], r"array 'y' is complex"),
    (
        "three-d",
        "d.npz",
        _npz_bytes(y=np.zeros((2, 3, 40))),
        ["--y", "y"],
        r"array 'y' has 3 dimensions \(2, 3, 40\)",
    ),
    (
        "scalar",
        "d.mat",
        _mat_bytes(y=np.zeros(10), Tss=np.float64(313.15)),
        ["--y", "y", "--xc", "Tss"],
        r"array 'Tss' is a scalar \(1 x 1\), not a signal",
    ),
    (
        "empty-array",
        "d.npz",
        _npz_bytes(y=np.zeros((0, 2))),
        ["--y", "y"],
        r"array 'y' is empty \(shape \(0, 2\)\)",
    ),
    ("empty-file", "d.csv", b"", ["--y", "a"], r"d.csv: the file is empty"),
    (
        "csv-without-header",
        "d.csv",
        "1,2\n3,4\n",
        ["--y", "a"],
        r"first row holds numbers, not column names",
    ),
    (
        "csv-duplicate-column",
        "d.csv",
        "a,b,a\n1,2,3\n",
        ["--y", "a"],
        r"column name 'a' appears twice in the header \(columns 1 and 3\)",
    ),
    (
        "csv-unnamed-column",
        "d.csv",
        "a,,b\n1,2,3\n",
        ["--y", "a"],
        r"column 2 of the header row has no name",
    ),
    (
        "csv-ragged",
        "d.csv",
        "a,b\n1,2\n3\n",
        ["--y", "a"],
        r"line 3 has 1 fields but the header names 2 columns",
    ),
    (
        "csv-header-only",
        "d.csv",
        "a,b\n",
        ["--y", "a"],
        r"header row is not followed by any data row",
    ),
    ("csv-not-utf8", "d.csv", b"a,b\n\xff\xfe,1\n", ["--y", "a"], r"not UTF-8 text \(byte 4\)"),
    (
        "chosen-twice",
        "d.csv",
        GOOD_CSV,
        ["--y", "a", "--xc", "a"],
        r"'a' is chosen twice \(as y and as xc\)",
    ),
    (
        "hdf5-mat",
        "d.mat",
        _v73_mat(),
        ["--y", "y"],
        r"v7.3 \(HDF5\) .mat files are not supported; in MATLAB save it with -v7",
    ),
    (
        "not-a-mat",
        "d.mat",
        b"this is no MATLAB file at all" * 10,
        ["--y", "y"],
        r"not a MATLAB .mat file",
    ),
    (
        "pickled-npz-member",
        "d.npz",
        _pickled_npz(),
        ["--y", "y"],
        r"array 'y' holds Python objects \(pickled data\), which confaudit does not load",
    ),
    (
        "pickle-renamed-npz",
        "d.npz",
        b"\x80\x04\x95" + b"\x00" * 40,
        ["--y", "y"],
        r"a Python pickle, not a .npz archive; confaudit never unpickles",
    ),
    (
        "npy-renamed-npz",
        "d.npz",
        b"\x93NUMPY\x01\x00" + b" " * 40,
        ["--y", "y"],
        r"a single .npy array, not a .npz archive",
    ),
    (
        "unknown-extension",
        "d.xlsx",
        b"PK\x03\x04",
        ["--y", "y"],
        r"d.xlsx: unknown file type \('.xlsx'\); confaudit reads .mat, .npz, .csv",
    ),
    (
        "no-sample-time",
        "d.csv",
        GOOD_CSV,
        ["--y", "a", "--no-ts"],
        r"--sample-time: not given, and an array file does not say",
    ),
    (
        "y-offset-count",
        "d.csv",
        GOOD_CSV,
        ["--y", "a,b", "--y-offset", "1,2,3"],
        r"--y-offset: 3 values for 2 channels of y",
    ),
    (
        "y-offset-nan",
        "d.csv",
        GOOD_CSV,
        ["--y", "a", "--y-offset", "nan"],
        r"--y-offset: 'nan' is not a finite number",
    ),
    (
        "bad-start-time",
        "d.csv",
        GOOD_CSV,
        ["--y", "a", "--start-time", "yesterday"],
        r"--start-time: 'yesterday' is neither an ISO 8601 time",
    ),
    ("no-y", "d.csv", GOOD_CSV, ["--xc", "a"], r"--y: not given: name the measurement"),
]


@pytest.mark.parametrize(
    ("name", "file", "content", "extra", "message"), MALFORMED, ids=[m[0] for m in MALFORMED]
)
def test_malformed_input_gets_one_clear_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    file: str,
    content: bytes | str,
    extra: list[str],
    message: str,
) -> None:
    src = tmp_path / file
    src.write_bytes(content.encode() if isinstance(content, str) else content)
    out = tmp_path / "out.mcap"
    ts = [] if "--no-ts" in extra else ["--sample-time", "1"]
    status, stdout, err = run(
        ["import", str(src), "-o", str(out), *[e for e in extra if e != "--no-ts"], *ts], capsys
    )
    assert status == 2, (name, stdout, err)
    assert err.startswith("confaudit import: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert re.search(message, err), err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [src]  # nothing half-written


def test_existing_output_is_kept_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "d.csv"
    src.write_text(GOOD_CSV)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"precious")
    args = ["import", str(src), "-o", str(out), "--y", "a", "--sample-time", "1"]
    status, _, err = run(args, capsys)
    assert status == 2 and "exists already" in err and out.read_bytes() == b"precious"
    status, _, err = run([*args, "--force"], capsys)
    assert (status, err) == (0, "")
    assert read_log(out).y[:, 0].tolist() == [1.0, 1.5, 1.25]


def test_ambiguous_and_square_orientation_is_said(tmp_path: Path) -> None:
    a = np.arange(12.0).reshape(3, 4)
    data = select_signals(parse_array_bytes(_npz_bytes(y=a), "npz", "s.npz"), {"y": ["y"]})
    assert data.samples == 4  # the longer axis is time
    np.testing.assert_array_equal(data.signals["y"].values, a.T)
    assert data.describe()[-1] == (
        "note: the arrays share the lengths [3, 4]; the longer (4) is taken as the sample count"
    )
    sq = np.arange(9.0).reshape(3, 3)
    data = select_signals(parse_array_bytes(_npz_bytes(y=sq), "npz", "s.npz"), {"y": ["y"]})
    np.testing.assert_array_equal(data.signals["y"].values, sq)  # rows are samples
    assert data.describe()[0] == "y  <- y: 3 x 3 (samples x channels), 3 channels"


def test_mat_vectors_and_listing(tmp_path: Path) -> None:
    f = parse_array_bytes(
        _mat_bytes(a=np.arange(5.0), b=np.arange(5.0)[:, None], c={"s": 1.0}), "mat", "v.mat"
    )
    assert f.names == ("a", "b", "c")
    assert f.listing() == "a (1 x 5), b (5 x 1), c (1 x 1)"
    data = select_signals(f, {"y": ["a", "b"]})
    np.testing.assert_array_equal(data.signals["y"].values, np.c_[np.arange(5.0), np.arange(5.0)])
    with pytest.raises(
        ImportDataError, match=r"array 'c' is not numeric \(a MATLAB cell or struct"
    ):
        select_signals(f, {"y": ["c"]})


# -- hypothesis: the parsers ------------------------------------------------------------------


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def signal_arrays(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    n = draw(st.integers(6, 40))
    ny = draw(st.integers(1, 4))
    nc = draw(st.integers(1, 5))
    y = draw(hnp.arrays(np.float64, (n, ny), elements=finite))
    xc = draw(hnp.arrays(np.float64, (n, nc), elements=finite))
    return y, xc


@settings(max_examples=60, deadline=None)
@given(signal_arrays(), st.booleans(), st.booleans(), st.booleans())
def test_npz_round_trips_in_either_orientation(
    arrays: tuple[np.ndarray, np.ndarray], ty: bool, tc: bool, vector: bool
) -> None:
    y, xc = arrays
    stored_y = y[:, 0] if vector and y.shape[1] == 1 else (y.T if ty else y)
    f = parse_array_bytes(_npz_bytes(meas=stored_y, state=xc.T if tc else xc), "npz", "h.npz")
    data = select_signals(f, {"y": ["meas"], "xc": ["state"]})
    assert data.samples == y.shape[0]
    np.testing.assert_array_equal(data.signals["y"].values, y)
    np.testing.assert_array_equal(data.signals["xc"].values, xc)


@settings(max_examples=60, deadline=None)
@given(signal_arrays(), st.sampled_from(["\n", "\r\n"]), st.booleans())
def test_csv_round_trips_exactly(
    arrays: tuple[np.ndarray, np.ndarray], newline: str, bom: bool
) -> None:
    y, xc = arrays
    names = [f"y{j}" for j in range(y.shape[1])] + [f"xc {j}" for j in range(xc.shape[1])]
    rows = [", ".join(names)] + [
        ",".join(repr(float(v)) for v in row) for row in np.hstack([y, xc])
    ]
    text = ("\ufeff" if bom else "") + newline.join(rows) + newline
    f = parse_array_bytes(text.encode(), "csv", "h.csv")
    data = select_signals(f, {"y": names[: y.shape[1]], "xc": names[y.shape[1] :]})
    np.testing.assert_array_equal(data.signals["y"].values, y)
    np.testing.assert_array_equal(data.signals["xc"].values, xc)


def _valid_files() -> dict[str, bytes]:
    return {
        "npz": _npz_bytes(y=np.arange(20.0).reshape(2, 10), xc=np.ones((10, 3))),
        "mat": _mat_bytes(y=np.arange(20.0).reshape(2, 10), xc=np.ones((10, 3))),
        "csv": GOOD_CSV.encode(),
    }


VALID = _valid_files()


def damaged(kinds: list[str]) -> st.SearchStrategy[tuple[str, bytes]]:
    @st.composite
    def strategy(draw: st.DrawFn) -> tuple[str, bytes]:
        kind = draw(st.sampled_from(kinds))
        how = draw(st.sampled_from(["random", "flip", "cut", "prefix"]))
        good = VALID[kind]
        if how == "random":
            return kind, draw(st.binary(max_size=600))
        if how == "prefix":
            magic = {"npz": b"PK\x03\x04", "mat": good[:128], "csv": b"a,b\n"}[kind]
            return kind, magic + draw(st.binary(max_size=400))
        if how == "cut":
            return kind, good[: draw(st.integers(0, len(good) - 1))]
        data = bytearray(good)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
        return kind, bytes(data)

    return strategy()


def _parse_and_select_all(kind: str, data: bytes) -> None:
    messages = []
    try:
        f = parse_array_bytes(data, kind, f"g.{kind}")  # type: ignore[arg-type]
    except ImportDataError as exc:
        messages.append(str(exc))
    else:
        for name in [*f.names, "missing"]:
            try:
                select_signals(f, {"y": [name]})
            except ImportDataError as exc:
                messages.append(str(exc))
    assert all("\n" not in m and m.startswith(f"g.{kind}: ") for m in messages)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(damaged(["npz", "csv"]))
def test_garbage_gives_import_data_error_never_a_traceback(case: tuple[str, bytes]) -> None:
    _parse_and_select_all(*case)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(damaged(["mat"]))
def test_garbage_mat_gives_import_data_error(case: tuple[str, bytes]) -> None:
    # each example that passes the header check costs a child process (~0.4 s)
    _parse_and_select_all(*case)


def test_mat_that_crashes_scipy_is_refused_not_fatal() -> None:
    """Found by the test above: array flags 0x79 (complex, global, logical) on a double
    matrix make scipy.io.loadmat 1.17 segfault in-process; the child just dies."""
    data = bytearray(VALID["mat"])
    assert data[128] == 14 and data[144] == 6  # miMATRIX, then array flags: class double
    data[145] = 0x79
    with pytest.raises(ImportDataError, match=r"g.mat: damaged or unreadable .mat file"):
        parse_array_bytes(bytes(data), "mat", "g.mat")


def test_zip_that_is_not_npz_members() -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("y.npy", b"not an npy header at all")
    f = parse_array_bytes(buf.getvalue(), "npz", "z.npz")
    assert f.names == ("y",)
    with pytest.raises(ImportDataError, match=r"z.npz: member 'y' is not a .npy array"):
        select_signals(f, {"y": ["y"]})
    with pytest.raises(ImportDataError, match=r"z.npz: member 'y' is not a .npy array"):
        f.array("y")


def test_encodings_of_the_cli_are_the_layouts() -> None:
    from confaudit.cli.import_ import ENCODINGS
    from confaudit.logs.schemas import Encoding

    assert tuple(e.value for e in Encoding) == ENCODINGS


# -- the writer and the reader of the import metadata -------------------------------------------


def test_write_arrays_checks_what_it_is_given(model_ks: Model) -> None:
    from confaudit.errors import RecordError
    from confaudit.logs.write import write_arrays

    y, xc = np.zeros((10, 2)), np.zeros((10, 3))
    good = {"source_file": "a.csv", "source_sha256": "ab" * 32, "y_offset": "[1.0, 2.0]"}
    buf = io.BytesIO()
    result = write_arrays(buf, {"y": y, "xc": xc}, sample_time=0.5, extra_metadata=good)
    assert (result.samples, result.messages, result.topics) == (10, 20, 2)
    cases = [
        ({"xc": xc}, {}, "needs the measurement y"),
        ({"y": y, "w": y}, {}, "unknown signal w"),
        ({"y": y, "xc": xc[:9]}, {}, "different numbers of samples"),
        ({"y": y[:, 0]}, {}, r"\(samples, n\) array"),
        ({"y": y}, {"samples": "3"}, "may not override samples"),
        ({"y": y}, {"seed": "3"}, "may not override seed"),
        ({"y": y}, {"source_sha256": "XYZ"}, "64 lower-case hex digits"),
        ({"y": y}, {"y_offset": "[1.0]"}, "has 1 values but y has 2 channels"),
        ({"y": y}, {"y_offset": "[1.0, NaN]"}, "JSON list of finite numbers"),
        ({"y": y}, {"y_offset": "40"}, "JSON list of finite numbers"),
        ({"y": y}, {"source_file": "a\nb"}, "printable file name"),
    ]
    for signals, extra, message in cases:
        with pytest.raises(RecordError, match=message):
            write_arrays(io.BytesIO(), signals, sample_time=0.5, extra_metadata=extra)
    with pytest.raises(RecordError, match="sample_time"):
        write_arrays(io.BytesIO(), {"y": y}, sample_time=0.0)
    with pytest.raises(RecordError, match="xc has 2 channels but the model expects 3"):
        write_arrays(io.BytesIO(), {"y": y, "xc": y}, sample_time=0.5, model=model_ks)
    with pytest.raises(RecordError, match="differs from the model's 0.5"):
        write_arrays(io.BytesIO(), {"y": y}, sample_time=1.0, model=model_ks)


def test_audit_refuses_a_model_whose_offset_disagrees_with_the_log(
    recorded: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    log = tmp_path / "npz.mcap"
    _import_npz(recorded, capsys, log)
    other = load_model(recorded["dir"] / "ks-offset.toml")
    moved = replace(other, controller=replace(other.controller, y_offset=np.array([1.5, -2.5])))
    save_model(moved, tmp_path / "moved.toml")
    status, _, err = run(["audit", str(log), "--model", str(tmp_path / "moved.toml")], capsys)
    assert status == 2
    assert (
        "the log's metadata y_offset [1.5, -2.0] differs from the model's controller.y_offset [1.5, -2.5]"
        in err
    )


def test_malformed_y_offset_metadata_is_a_log_error(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from confaudit.errors import LogError
    from confaudit.logs.schemas import Encoding, channel_encoding

    enc = channel_encoding(Encoding.PROTOBUF)
    with open(tmp_path / "foreign.mcap", "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
        cid = w.register_channel("/plant/y", enc.message_encoding, sid)
        for k, p in enumerate(enc.encode(np.ones((5, 2)))):
            w.add_message(cid, k * 10**9, p, k * 10**9, sequence=k)
        w.add_metadata("confaudit", {"y_offset": "[1, 2, 3]"})
        w.finish()
    log = read_log(tmp_path / "foreign.mcap")
    with pytest.raises(LogError, match="metadata y_offset: has 3 values but y has 2 channels"):
        _ = log.y_offset
