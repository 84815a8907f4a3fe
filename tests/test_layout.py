"""The package layout as DESIGN.md draws it: every import of the product is one its "may
import" table allows, no module imports itself back through others (no import cycle), and no
function is longer than a screen.

The imports are read from the source (``ast``), not by importing: a lazy import inside a
function counts like one at the top of a module (a cycle through a lazy import is still a
cycle, just one that bites later)."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("schemas", "tsc", "ingest", "warehouse", "flows", "reports")
MAX_FUNCTION_LINES = 60


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the product."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> list[str]:
    """Every module ``path`` imports (``from a import b`` names ``a.b`` when that is a module
    of the product, else ``a``), top level or inside functions, relative imports resolved."""
    out: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = list(path.relative_to(ROOT).with_suffix("").parts)
                anchor = here[: len(here) - node.level]
                base = ".".join([*anchor, base] if base else anchor)
            out += [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                    for a in node.names]
    return out


def _design_table() -> dict[str, tuple[set[str], set[str]]]:
    """DESIGN.md's package table: package -> (project modules or packages it may import,
    third-party packages it may import), from the backticked names of its two "may import"
    columns."""
    text = (ROOT / "DESIGN.md").read_text()
    rows: dict[str, tuple[set[str], set[str]]] = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not cells[0].startswith("`"):
            continue
        package = cells[0].strip("`/ ")
        if package in PACKAGES:
            rows[package] = (set(re.findall(r"`([\w.]+)`", cells[2])),
                             set(re.findall(r"`([\w.]+)`", cells[3])))
    return rows


def _allowed(target: str, allowed: set[str]) -> bool:
    """``target`` is one of ``allowed`` or inside one of them (``tsc`` allows ``tsc.dtw``)."""
    return any(target == a or target.startswith(a + ".") for a in allowed)


def test_design_md_has_a_row_for_every_package():
    assert set(_design_table()) == set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_follow_the_may_import_table(package):
    project, third_party = _design_table()[package]
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    wrong = []
    for name, path in MODULES.items():
        if name.split(".")[0] != package:
            continue
        for target in _imports(path):
            top = target.split(".")[0]
            if top == package or top in stdlib:
                continue
            ok = _allowed(target, project) if top in PACKAGES else top in third_party
            if not ok:
                wrong.append(f"{name} imports {target}")
    assert not wrong, "not in DESIGN.md's 'may import' table (change the code or the table):\n" \
        + "\n".join(sorted(set(wrong)))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, or of one importing
    itself (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, edges = work[-1]
            nxt = next(edges, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    comp.append(member)
                    if member == node:
                        break
                if len(comp) > 1 or node in graph[node]:
                    found.append(sorted(comp))
    return found


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"a"}}) == [["a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules():
    graph = {name: {t for t in _imports(path) if t in MODULES} for name, path in MODULES.items()}
    assert _cycles(graph) == []


def _long_functions(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES:
                out.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    return out


def test_no_function_longer_than_a_screen():
    long = [f for path in MODULES.values() for f in _long_functions(path)]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_every_product_package_is_shipped_by_pyproject():
    # setuptools ships only the packages listed, not their sub-packages: a new sub-package
    # missing here works in the editable checkout and is absent from a built install.
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for package in PACKAGES for p in (ROOT / package).rglob("__init__.py")}
    assert found - listed == set(), f"packages not in pyproject.toml: {sorted(found - listed)}"
    absent = [name for name in listed if not (ROOT / name.replace(".", "/")).is_dir()]
    assert absent == [], f"pyproject.toml lists absent packages: {absent}"
