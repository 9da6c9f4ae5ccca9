"""The package's module structure (issue 15): no import cycle inside shgrad_addon, no
`from x import _private` across modules, no hand-written module far over 600 lines, and the
core's walls hold for every core module (not only those core/__init__.py imports).

Imports are read from the source (ast), including those inside functions, so a cycle hidden
in a lazy import counts; imports under `if TYPE_CHECKING:` never run and do not count.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "shgrad_addon"
MAX_LINES = 620   # "no hand-written module over ~600 lines"; lobe tables and the like are generated elsewhere


def _modules() -> dict:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _runtime_imports(name: str, path: Path):
    """(module imported, names imported from it, line) for every import of shgrad_addon that runs."""
    tree = ast.parse(path.read_text(), filename=str(path))
    type_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            type_only.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("shgrad_addon"):
                    yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("shgrad_addon"):
                yield target, [a.name for a in node.names], node.lineno


def _graph() -> dict:
    graph = {name: set() for name in MODULES}
    for name, path in MODULES.items():
        for target, names, _ in _runtime_imports(name, path):
            for n in names or [None]:
                sub = f"{target}.{n}" if n else target
                dep = sub if sub in MODULES else target
                if dep in MODULES and dep != name:
                    graph[name].add(dep)
    return graph


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan, iteratively)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_checker_finds_a_cycle_and_ignores_what_does_not_run():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_inside_the_package():
    assert len(MODULES) > 40
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_no_private_name_is_imported_from_another_module():
    found = []
    for name, path in MODULES.items():
        for target, names, line in _runtime_imports(name, path):
            for n in names:
                if n.startswith("_") and f"{target}.{n}" not in MODULES:   # (a private module is fine)
                    found.append(f"{path.relative_to(ROOT)}:{line} imports {n} from {target}")
    assert not found, "\n".join(found)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_stay_small(name):
    lines = MODULES[name].read_text().count("\n")
    assert lines <= MAX_LINES, f"{MODULES[name].relative_to(ROOT)} has {lines} lines (limit ~600)"


def test_preview_bake_stays_small():
    tree = ast.parse(MODULES["shgrad_addon.core.bake"].read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "PreviewBake")
    assert cls.end_lineno - cls.lineno + 1 <= 400


def test_core_modules_never_import_blender_or_render_code():
    walls = ("bpy", "gpu", "mathutils", "bmesh", "moderngl", "OpenImageIO", "shgrad_addon.blender",
             "shgrad_addon.render")
    found = []
    for name, path in MODULES.items():
        if not name.startswith("shgrad_addon.core"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            if isinstance(node, ast.ImportFrom) and node.level >= 2:
                mods = ["shgrad_addon." + (node.module or "")]
            found += [f"{name} imports {m}" for m in mods if any(m == w or m.startswith(w + ".") for w in walls)]
    assert not found, found
