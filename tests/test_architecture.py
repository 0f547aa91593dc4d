"""The house, checked from the source: layers, no cycles, no climbing back up.

The import graph is read with :mod:`ast` (every ``import`` and ``from ... import`` in a
module, also those inside functions and ``TYPE_CHECKING`` blocks: a lazy import is still a
dependency). Layers, lowest first::

    base      confaudit._version, errors, limits, _validate, _atomic, _exactsum, _files, _jit
    model     confaudit.model
    maths     confaudit.maths        logs   confaudit.logs      (never each other)
    audit     confaudit.audit        (where a log meets the theory)
    outputs   confaudit.outputs
    workflows confaudit.workflows
    top       confaudit.cli, confaudit.api, confaudit._kernelbuild, the package itself
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

import confaudit

SRC = Path(confaudit.__file__).parent
BASE = {
    "_version", "errors", "limits", "_validate", "_atomic", "_exactsum", "_files", "_jit",
}  # fmt: skip
RANK = {"model": 1, "maths": 2, "logs": 2, "audit": 3, "outputs": 4, "workflows": 5}
TOP = 6
SIBLINGS_APART = {frozenset({"maths", "logs"})}


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def imports_of(path: Path, name: str, known: set[str]) -> Iterator[tuple[str, int]]:
    """``(imported module, line)`` for every import of ``confaudit`` code in the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "confaudit":
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target.split(".")[0] != "confaudit":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                # ``from pkg import module`` depends on the module, not on pkg's face
                yield (sub if sub in known else target), node.lineno


def graph() -> dict[str, set[tuple[str, int]]]:
    mods = all_modules()
    known = set(mods)
    return {name: set(imports_of(path, name, known)) for name, path in mods.items()}


def layer(module: str) -> tuple[str, int]:
    parts = module.split(".")
    if len(parts) == 1:
        return "top", TOP + 1  # the package's own face may use everything
    head = parts[1]
    if head in BASE and len(parts) == 2:
        return "base", 0
    if head in RANK:
        return head, RANK[head]
    return head, TOP  # cli, api, __main__, _kernelbuild


def test_every_module_has_a_layer() -> None:
    for name in all_modules():
        head = name.split(".")[1] if "." in name else ""
        assert not head or head in BASE | set(RANK) | {"cli", "api", "__main__", "_kernelbuild"}, (
            f"{name}: not in a layer of the house (see this test's docstring)"
        )


def test_no_import_climbs_a_layer() -> None:
    bad = []
    for src, targets in graph().items():
        s_layer, s_rank = layer(src)
        for dst, line in targets:
            d_layer, d_rank = layer(dst)
            if d_rank > s_rank:
                bad.append(f"{src}:{line} imports {dst} ({s_layer} -> {d_layer}, a higher layer)")
            elif frozenset({s_layer, d_layer}) in SIBLINGS_APART:
                bad.append(f"{src}:{line} imports {dst} ({s_layer} and {d_layer} stay apart)")
    assert not bad, "\n".join(bad)


def test_no_import_cycles() -> None:
    g = {src: {dst for dst, _ in targets if dst != src} for src, targets in graph().items()}
    cycles = _strongly_connected(g)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(sorted(c)) for c in cycles)


def _strongly_connected(g: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's algorithm, iterative: the components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []
    counter = 0
    for root in g:
        if root in index:
            continue
        work = [(root, iter(sorted(g.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(comp)
                continue
            if child not in g:
                continue
            if child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(g.get(child, ())))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return out


@pytest.mark.parametrize(
    ("edges", "expected"),
    [
        ({"a": {"b"}, "b": {"a"}}, [{"a", "b"}]),
        ({"a": {"b"}, "b": {"c"}, "c": set()}, []),
        ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [{"a", "b", "c"}]),
    ],
)
def test_the_cycle_finder_finds_cycles(edges, expected) -> None:
    assert _strongly_connected(edges) == expected


def test_the_layer_check_sees_a_climb(tmp_path) -> None:
    """The checker itself can fail: a maths module importing a log reader is caught."""
    bad = tmp_path / "confaudit" / "maths" / "x.py"
    bad.parent.mkdir(parents=True)
    bad.write_text("def f():\n    from confaudit.logs.read import read_log\n")
    found = list(imports_of(bad, "confaudit.maths.x", {"confaudit.logs.read"}))
    assert found == [("confaudit.logs.read", 2)]
    assert frozenset({layer("confaudit.maths.x")[0], layer(found[0][0])[0]}) in SIBLINGS_APART
