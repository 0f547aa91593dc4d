"""The lattice search of ``confaudit exposure`` against full enumeration.

:func:`confaudit.maths.monotone.learn_monotone` is held to a brute force over all subsets
on seeded random monotone functions (and shown to end on dual families when the function
is not monotone); the exposure's lattice search is held to the enumeration's minimal
sets on random loops of up to 12 channels (:func:`attacker_refs.wide_model`), including
loops where everything leaks and where nothing does.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest

from attacker_refs import random_model, wide_model
from confaudit.cli import main
from confaudit.errors import ModelError
from confaudit.maths.access import Estimate
from confaudit.maths.exposure import (
    ENUMERATE_UP_TO,
    MAX_LATTICE_CHANNELS,
    exposure,
    resolve_search,
)
from confaudit.maths.monotone import add_edge, learn_monotone
from confaudit.model.file import save_model
from confaudit.model.records import Controller, Model, Plant
from confaudit.outputs.exposure_report import write_exposure_report
from confaudit.outputs.exposure_text import exposure_summary


def _brute(n: int, f) -> tuple[set[int], set[int]]:
    """Minimal true and maximal false sets by definition, over all ``2^n`` subsets."""
    true = [x for x in range(1 << n) if f(x)]
    false = [x for x in range(1 << n) if not f(x)]
    minimal = {x for x in true if not any(y != x and y & ~x == 0 for y in true)}
    maximal = {x for x in false if not any(y != x and x & ~y == 0 for y in false)}
    return minimal, maximal


def _random_monotone(rng: random.Random, n: int):
    gens = [rng.getrandbits(n) & rng.getrandbits(n) for _ in range(rng.randint(0, 6))]
    return gens, lambda x: any(g & ~x == 0 for g in gens)


def test_learn_monotone_equals_brute_force() -> None:
    rng = random.Random(7)
    for _ in range(200):
        n = rng.randint(1, 10)
        gens, f = _random_monotone(rng, n)
        calls: list[int] = []

        def counted(x: int, f=f, calls=calls) -> bool:
            calls.append(x)
            return f(x)

        r = learn_monotone(n, counted)
        minimal, maximal = _brute(n, f)
        assert set(r.minimal_true) == minimal, gens
        assert set(r.maximal_false) == maximal, gens
        assert r.conflicts == 0
        assert len(calls) == len(set(calls)) == len(r.evaluated)  # each set at most once
        # the cost bound of Dualize and Advance: n + 1 evaluations per set found, + 2
        assert len(calls) <= (n + 1) * (len(minimal) + len(maximal)) + 2


def test_minimal_transversals_by_brute_force() -> None:
    rng = random.Random(3)
    for _ in range(100):
        n = rng.randint(1, 8)
        edges = [rng.getrandbits(n) | (1 << rng.randrange(n)) for _ in range(rng.randint(1, 5))]
        tr = [0]
        for e in edges:
            tr = add_edge(tr, e)
        hits = [x for x in range(1 << n) if all(x & e for e in edges)]
        assert set(tr) == {x for x in hits if not any(y != x and y & ~x == 0 for y in hits)}
        assert len(tr) == len(set(tr))


def test_non_monotone_function_still_gives_dual_families() -> None:
    """A monotone function with some values flipped (a marginal verdict): the search
    ends, on dual families, and counts the evaluated sets that disagree."""
    rng = random.Random(11)
    for _ in range(100):
        n = rng.randint(2, 9)
        _, f = _random_monotone(rng, n)
        flipped = {rng.getrandbits(n) for _ in range(3)}
        g = lambda x, f=f, flipped=flipped: f(x) != (x in flipped)  # noqa: E731
        r = learn_monotone(n, g)
        true, false = set(r.minimal_true), set(r.maximal_false)
        full = (1 << n) - 1
        h = [full & ~b for b in false]
        dual = [0]
        for e in h:
            dual = add_edge(dual, e)
        assert true == set(dual)  # the two families are dual
        wrong = sum(v != any(a & ~x == 0 for a in true) for x, v in r.evaluated.items())
        assert r.conflicts == wrong
        if not flipped & set(r.evaluated):
            assert (true, false) == _brute(n, f)


#: Random wide loops of 6 to 10 channels (quick), and of 12 (slow).
QUICK = [(3, 3), (4, 4), (5, 5), (6, 4), (3, 7)]
TWELVE = [(6, 6), (7, 5), (4, 8)]


def _loops(shapes: list[tuple[int, int]]):
    """``(model, label)``: random wide loops of the ``(p, m)`` asked, then the trivial
    ones."""
    for seed, (p, m) in enumerate(shapes):
        yield wide_model(seed, p, m), f"wide {seed} {p}+{m}"
    # the controller reads no sensor and no actuator reveals anything: nothing leaks
    rng = np.random.default_rng(5)
    plant = Plant(
        0.5 * np.eye(2),
        rng.standard_normal((2, 3)),
        rng.standard_normal((4, 2)),
        np.eye(2),
        np.eye(4),
    )
    ctrl = Controller(
        np.diag([0.5, -0.4]),
        0.1 * rng.standard_normal((2, 4)),
        np.zeros((3, 2)),
        np.zeros((3, 4)),
        np.eye(2),
    )
    yield Model(1.0, ctrl, plant, "defended, silent"), "nothing leaks"
    # a controller without state: the empty tap set already knows x_c (none)
    ctrl0 = Controller(
        np.zeros((1, 1)), np.zeros((1, 4)), np.zeros((3, 1)), 0.1 * rng.standard_normal((3, 4))
    )
    yield Model(1.0, ctrl0, plant, "deadbeat"), "everything leaks"


@pytest.mark.parametrize("estimate", [Estimate.PREDICTOR, Estimate.FILTER])
def test_lattice_equals_enumeration(estimate: Estimate) -> None:
    _compare(estimate, QUICK)


@pytest.mark.slow
def test_lattice_equals_enumeration_at_twelve_channels() -> None:
    _compare(Estimate.PREDICTOR, TWELVE)


def _compare(estimate: Estimate, loops: list[tuple[int, int]]) -> None:
    trivial = {"nothing leaks": False, "everything leaks": False}
    shapes = set()
    for model, label in _loops(loops):
        enum = exposure(model, estimate, search="enumeration", workers=2)
        lat = exposure(model, estimate, search="lattice")
        assert set(lat.minimal_leaking) == set(enum.minimal_leaking), label
        assert set(lat.minimal_protect) == set(enum.minimal_protect), label
        assert lat.search == "lattice" and enum.search == "enumeration"
        assert enum.sets_judged == enum.tap_sets and enum.complete
        assert lat.inconsistent_sets == 0 and lat.monotonicity_violations == 0
        # every judged row is the enumeration's row of that tap set
        for r in lat.rows:
            assert r.verdict == enum.row(*r.key).verdict, (label, r.key)
        if label in trivial:
            trivial[label] = True
            assert lat.sets_judged <= 2
            if label == "nothing leaks":
                assert not lat.minimal_leaking and not lat.minimal_protect
            else:
                assert lat.minimal_leaking == (((), ()),) and not lat.minimal_protect
        shapes.add(tuple(sorted({len(s) + len(a) for s, a in enum.minimal_leaking})))
    assert all(trivial.values())
    # several minimal leaking sets of different sizes, in some loop
    assert any(len(sizes) >= 2 for sizes in shapes), shapes


def test_lattice_on_the_random_loops_of_the_recursion_tests() -> None:
    for s in range(6):
        model = random_model(s, feedthrough=s % 2 == 0, defended=s % 3 == 0)
        for est in Estimate:
            enum = exposure(model, est, lag=3, search="enumeration", workers=1)
            lat = exposure(model, est, lag=3, search="lattice")
            assert set(lat.minimal_leaking) == set(enum.minimal_leaking), (s, est)
            assert set(lat.minimal_protect) == set(enum.minimal_protect), (s, est)


def test_auto_switches_at_twelve_channels() -> None:
    assert ENUMERATE_UP_TO == 12
    assert resolve_search(wide_model(1, 6, 6)) == "enumeration"
    assert resolve_search(wide_model(1, 6, 6), "lattice") == "lattice"
    big = wide_model(1, 7, 6)
    assert resolve_search(big) == "lattice"
    with pytest.raises(ModelError, match="unknown search"):
        resolve_search(big, "bisect")
    exp = exposure(big)
    assert exp.search == "lattice" and exp.sets_judged < exp.tap_sets == 2**13


def test_cli_json_text_and_report_say_how_many_were_judged(tmp_path: Path, capsys) -> None:
    path = tmp_path / "wide.toml"
    save_model(wide_model(2, 5, 4), path)
    out, md = tmp_path / "w.json", tmp_path / "w.md"
    assert (
        main(
            ["exposure", str(path), "--search", "lattice", "--json", str(out), "--report", str(md)]
        )
        == 0
    )
    text = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["search"] == "lattice" and doc["tap_sets"] == 2**9
    assert doc["rows_complete"] is False and doc["sets_judged"] == len(doc["rows"])
    assert doc["inconsistent_sets"] == 0
    judged = f"judged {doc['sets_judged']:,} of the 2^9 = 512 tap sets"
    assert judged in text
    assert judged in md.read_text()
    assert not list(tmp_path.glob("w-*.png"))  # no heat map of a mostly unjudged grid
    assert main(["exposure", str(path), "--json", str(out), "--force"]) == 0
    doc2 = json.loads(out.read_text())
    assert doc2["rows_complete"] is True and len(doc2["rows"]) == 2**9
    assert doc2["minimal_leaking"] == doc["minimal_leaking"]
    assert doc2["minimal_protect"] == doc["minimal_protect"]
    capsys.readouterr()


def test_lattice_refuses_beyond_its_bound(tmp_path: Path, capsys) -> None:
    n_y, n_u = 33, 32
    assert n_y + n_u > MAX_LATTICE_CHANNELS
    rng = np.random.default_rng(0)
    plant = Plant(
        0.5 * np.eye(2),
        rng.standard_normal((2, n_u)),
        rng.standard_normal((n_y, 2)),
        np.eye(2),
        np.eye(n_y),
    )
    ctrl = Controller(0.1 * np.eye(1), np.zeros((1, n_y)), np.zeros((n_u, 1)), np.zeros((n_u, n_y)))
    model = Model(1.0, ctrl, plant, "very wide")
    with pytest.raises(ModelError, match="at most 64 channels"):
        exposure(model)
    path = tmp_path / "vw.toml"
    save_model(model, path)
    assert main(["exposure", str(path)]) == 2
    assert "65 channels" in capsys.readouterr().err


def test_summary_and_report_of_enumeration_say_every_set(tmp_path: Path) -> None:
    exp = exposure(wide_model(0, 3, 3), workers=1)
    assert "every tap set judged: enumeration" in exposure_summary([exp])
    written = write_exposure_report([exp], tmp_path / "r.md", "wide")
    assert "(enumeration)" in (tmp_path / "r.md").read_text() and len(written) == 2
