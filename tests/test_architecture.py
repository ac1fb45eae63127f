"""The layers of docs/architecture.md, checked on the source: every import under src/ (also
those inside functions; not those under ``if TYPE_CHECKING:``) is parsed, then

- no import cycle anywhere, and none either when the imports under ``if TYPE_CHECKING:``
  count too (a type-only circle says that two files cannot be read apart);
- no library module imports ``unvail.commands`` (only the CLI and the commands themselves);
- each package imports only the layers below it (``ALLOWED``), and ``unvail_model`` neither
  rclpy nor torch; inside ``unvail``, each room only the rooms below it (``ROOMS``);
- no module is longer than ``MAX_LINES`` unless it says why (a ``# long module:`` comment).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = ("unvail_model", "unvail_ros", "unvail_policy", "unvail_ue", "unvail_bs",
            "unvail_uav", "unvail_teleop", "unvail")

#: package -> the project packages it may import (besides itself). Lower layers first.
ALLOWED: dict[str, set[str]] = {
    "unvail_model": set(),
    "unvail_ros": {"unvail_model"},
    "unvail_policy": {"unvail_model"},
    "unvail_ue": {"unvail_model", "unvail_ros"},
    "unvail_bs": {"unvail_model", "unvail_ros"},
    "unvail_uav": {"unvail_model", "unvail_ros", "unvail_policy"},
    "unvail_teleop": {"unvail_model", "unvail_ros", "unvail_policy"},
    "unvail": {"unvail_model", "unvail_ros", "unvail_policy", "unvail_ue", "unvail_bs",
               "unvail_uav", "unvail_teleop"},
}
#: Rooms of ``unvail`` -> the other rooms they may import (``cli`` and ``commands`` any).
ROOMS: dict[str, set[str]] = {
    "bags": set(),
    "data": {"bags"},
    "report": set(),
    "system": {"bags", "data", "report"},
    "runs": {"bags", "data", "report", "system", "live"},
    "sweeps": {"bags", "data", "report", "system", "runs", "live"},
    "pipeline": {"bags", "data", "report", "system", "runs", "sweeps", "live"},
    "live": set(),
}
#: Third-party modules a layer must not import.
FORBIDDEN: dict[str, tuple[str, ...]] = {"unvail_model": ("rclpy", "torch")}
MAX_LINES = 600
LONG_MODULE_NOTE = "# long module:"


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        root = SRC / pkg / pkg
        if not root.is_dir():
            continue
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(SRC / pkg).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _walk(node: ast.AST, type_only: bool = False) -> Iterator[ast.AST]:
    """Every node below ``node``, skipping ``if TYPE_CHECKING:`` bodies unless ``type_only``."""
    for child in ast.iter_child_nodes(node):
        if not type_only and isinstance(child, ast.If) and _is_type_checking(child):
            for other in child.orelse:
                yield other
                yield from _walk(other)
            continue
        yield child
        yield from _walk(child, type_only)


def _imports(module: str, path: Path, type_only: bool = False) -> Iterator[tuple[str, int]]:
    """``(imported module, line)`` for every import of ``module`` (with ``type_only``, also
    those under ``if TYPE_CHECKING:``); ``from p import n`` names the submodule ``p.n`` when
    there is one."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in _walk(tree, type_only):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                yield (sub if sub in MODULES else target), node.lineno


GRAPH: dict[str, list[tuple[str, int]]] = {m: list(_imports(m, p)) for m, p in MODULES.items()}
#: ``GRAPH`` with the imports under ``if TYPE_CHECKING:`` too.
TYPED_GRAPH: dict[str, list[tuple[str, int]]] = {
    m: list(_imports(m, p, type_only=True)) for m, p in MODULES.items()}


def _package(module: str) -> str:
    return module.split(".")[0]


def test_the_source_tree_is_found() -> None:
    assert "unvail_model.engine" in MODULES and "unvail.cli" in MODULES
    assert any(t == "unvail_model.config" for t, _ in GRAPH["unvail.runs.runner"])
    # the type-only imports are seen where they are (the graph with them is larger)
    assert sum(map(len, TYPED_GRAPH.values())) > sum(map(len, GRAPH.values()))


def _cycles(graph: dict[str, list[tuple[str, int]]] | None = None) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    edges = {m: sorted({t for t, _ in deps if t in MODULES and t != m})
             for m, deps in (GRAPH if graph is None else graph).items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles() -> None:
    cycles = _cycles()
    assert not cycles, "import cycles (break them; docs/architecture.md):\n" + "\n".join(
        " <-> ".join(c) for c in cycles)


def test_no_type_only_import_cycles() -> None:
    cycles = [c for c in _cycles(TYPED_GRAPH)]
    assert not cycles, ("import cycles through imports under `if TYPE_CHECKING:` (a small "
                        "Protocol of what one side needs, or a module both import, breaks "
                        "them):\n" + "\n".join(" <-> ".join(c) for c in cycles))


def test_no_library_module_imports_the_commands() -> None:
    bad = [f"{MODULES[m]}:{line}: imports {t}" for m, deps in GRAPH.items()
           if not (m == "unvail.cli" or m.startswith("unvail.commands"))
           for t, line in deps if t == "unvail.commands" or t.startswith("unvail.commands.")]
    assert not bad, ("library code must not import the CLI's commands (move the function into "
                     "the library and call it from the command):\n" + "\n".join(bad))


def test_layers_import_only_the_layers_below() -> None:
    bad = []
    for m, deps in GRAPH.items():
        own = _package(m)
        for t, line in deps:
            top = _package(t)
            if top in ALLOWED and top != own and top not in ALLOWED[own]:
                bad.append(f"{MODULES[m]}:{line}: {own} imports {t}")
            if top in FORBIDDEN.get(own, ()):
                bad.append(f"{MODULES[m]}:{line}: {own} must not import {top}")
    assert not bad, "imports against the layers of docs/architecture.md:\n" + "\n".join(bad)


def test_rooms_of_unvail_import_only_the_rooms_below() -> None:
    bad = []
    for m, deps in GRAPH.items():
        parts = m.split(".")
        if parts[0] != "unvail" or len(parts) < 3 or parts[1] not in ROOMS:
            continue
        for t, line in deps:
            tp = t.split(".")
            if tp[0] == "unvail" and len(tp) > 1 and tp[1] != parts[1] and \
                    tp[1] not in ROOMS[parts[1]]:
                bad.append(f"{MODULES[m]}:{line}: unvail.{parts[1]} imports {t}")
    assert not bad, "imports against the rooms of docs/architecture.md:\n" + "\n".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_modules_are_short_or_say_why(module: str) -> None:
    text = MODULES[module].read_text(encoding="utf-8")
    lines = text.count("\n")
    assert lines <= MAX_LINES or LONG_MODULE_NOTE in text, (
        f"{MODULES[module]} has {lines} lines (> {MAX_LINES}): split it, or say why it is one "
        f"module in a '{LONG_MODULE_NOTE} ...' comment")
