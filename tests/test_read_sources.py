"""The log-source seam: a format defined in the test suite (one module's worth of code and
one entry in the table) is detected, read onto the grid and listed, with nothing else
changed; the table holds the formats the documentation names."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest

from confaudit.errors import LogError
from confaudit.logs import sources
from confaudit.logs.decode import Series
from confaudit.logs.logdata import ChannelInfo, Clock
from confaudit.logs.read import read_log
from confaudit.logs.sources import FORMATS, LogFormat, SourceDamage, UnrecognisedLogError

MAGIC = b"TINYLOG1\n"


class TinySource:
    """``TINYLOG1`` then lines ``TOPIC TIME_NS V1 V2 ...``; a line that does not parse is
    an undecodable message of no topic (counted in the notes)."""

    format = "tiny"
    profile = ""

    def __init__(self, path: Path) -> None:
        self.rows: dict[str, list[tuple[int, list[float]]]] = {}
        self.bad = 0
        for line in path.read_bytes()[len(MAGIC) :].decode().splitlines():
            parts = line.split()
            try:
                row = (int(parts[1]), [float(v) for v in parts[2:]])
            except (IndexError, ValueError):
                self.bad += 1
                continue
            self.rows.setdefault(parts[0], []).append(row)

    def topics(self) -> Sequence[str]:
        return sorted(self.rows)

    def series(self, topic: str, field: str | None, *, clock: Clock, allow_fast: bool) -> Series:
        if clock != "log":
            raise LogError(f"topic {topic}: a tiny log has no {clock} time")
        rows = self.rows[topic]
        values = np.array([v for _, v in rows], np.float64)
        times = np.array([t for t, _ in rows], np.int64)
        return Series(topic, field or "values", times, values, 0, False, "tiny")

    def topic_ids(self, topic: str) -> set[int]:
        return {self.topics().index(topic)}

    def damage(self) -> SourceDamage:
        notes = (f"{self.bad} lines do not parse",) if self.bad else ()
        return SourceDamage(damaged=bool(self.bad), notes=notes)

    def attachment(self, name: str) -> tuple[bytes | None, str | None]:
        return None, None

    def metadata(self) -> Sequence[tuple[str, Mapping[str, str]]]:
        return [("confaudit", {"sample_time": "0.01"})]

    def channels(self) -> tuple[ChannelInfo, ...]:
        return tuple(
            ChannelInfo(i, t, "text", "tiny", "", len(self.rows[t]))
            for i, t in enumerate(self.topics())
        )


TINY = LogFormat(
    name="tiny",
    description="tiny logs (.tiny)",
    magic=(MAGIC,),
    suffixes=(".tiny",),
    open=TinySource,
)


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sources, "FORMATS", (*FORMATS, TINY))


def test_a_format_registered_from_outside_is_read_onto_the_grid(tiny: None, tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    y = rng.normal(size=(50, 2))
    u = rng.normal(size=(25, 1))
    lines = [
        f"/plant/y {10_000_000 * k} {a:.17g} {b:.17g}" for k, (a, b) in enumerate(y) if k != 17
    ]
    lines += [f"/plant/u {20_000_000 * k + 3_000} {v[0]:.17g}" for k, v in enumerate(u)]
    lines.append("garbage")
    path = tmp_path / "run.log"  # no suffix of its own: the magic decides
    path.write_bytes(MAGIC + "\n".join(lines).encode())
    log = read_log(path)
    assert log.sample_time == 0.01 and log.sample_time_source == "metadata"
    assert log.samples == 50
    expect = y.copy()
    expect[17] = np.nan  # a lost message is a missing sample
    np.testing.assert_array_equal(log.y, expect)
    assert log.u is not None  # the actuator at half the rate: held between its messages
    np.testing.assert_array_equal(log.u[::2], u)
    np.testing.assert_array_equal(log.u[1::2], u)
    act = log.sources[1]
    assert (act.alignment, act.rate_hz, act.dropouts, act.missing_samples) == ("hold", 50.0, 0, 0)
    assert log.damage.damaged and log.damage.notes == ("1 lines do not parse",)
    assert log.damage.missing_ranges == ((17, 18),)
    assert [c.topic for c in log.channels] == ["/plant/u", "/plant/y"]
    with pytest.raises(LogError, match="no publish time"):
        read_log(path, clock="publish")


def test_the_refusal_lists_a_registered_format(tiny: None, tmp_path: Path) -> None:
    path = tmp_path / "x.bin"
    path.write_bytes(b"\x00\x01")
    with pytest.raises(UnrecognisedLogError, match=r"tiny logs \(\.tiny\)"):
        read_log(path)


def test_the_table_holds_the_formats_read() -> None:
    assert [f.name for f in FORMATS] == ["mcap", "rosbag1", "rosbag2", "ulog", "arrays"]
    assert [f.name for f in FORMATS if f.streams] == ["mcap"]
    assert sources.LOG_SUFFIXES == (".mcap", ".bag", ".db3", ".ulg")
    detected = sources.detect(Path(__file__).parent.parent / "sample_logs" / "three-tank-KS.mcap")
    assert detected.format.name == "mcap"
