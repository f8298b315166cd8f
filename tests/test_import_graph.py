"""The package imports point one way: no cycle, and no arrow up a layer.

Every module of ``acquire``, ``devices`` and ``processing`` is parsed (not imported) and each
``import`` statement is read, at module level and inside functions alike (a lazy import still
couples two modules). ``if TYPE_CHECKING:`` imports count too. The rules (issue 14):

- no module imports one that imports it back, directly or through others;
- ``devices`` never imports ``acquire`` or ``processing``;
- ``processing`` never imports ``acquire``, a driver (``devices.<plugin>.device``),
  ``devices.transport`` or an emulator.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("acquire", "devices", "processing")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The project module ``name`` refers to (a function or class import resolves to its
    module), or None for a third-party one."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Project modules imported anywhere in ``path`` (``from pkg import sub`` names ``sub``)."""
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                drop = node.level - 1 if is_package else node.level
                base = base[:len(base) - drop] if drop else base
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            names = [f"{prefix}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            target = _resolve(name, known)
            if target is not None and target != module:
                out.add(target)
    return out


def graph() -> dict[str, set[str]]:
    known = _modules()
    return {m: imports_of(m, p, known) for m, p in known.items()}


def _find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path ``[a, b, ..., a]``, or None."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(edges, white)
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = grey
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if colour.get(nxt, black) == grey:
                return [*stack[stack.index(nxt):], nxt]
            if colour.get(nxt) == white and (found := visit(nxt)):
                return found
        stack.pop()
        colour[node] = black
        return None

    for node in sorted(edges):
        if colour[node] == white and (found := visit(node)):
            return found
    return None


def _is_package_init(module: str, target: str) -> bool:
    """``devices`` imported by ``devices.x``: Python runs the package first anyway, and the
    package's ``__init__`` re-exports are not a layer of their own."""
    return module.startswith(target + ".")


def _forbidden(module: str, target: str) -> str | None:
    top = module.split(".", maxsplit=1)[0]
    if top == "devices" and target.split(".", maxsplit=1)[0] in {"acquire", "processing"}:
        return "devices never import acquire or processing"
    if top == "processing":
        parts = target.split(".")
        if parts[0] == "acquire":
            return "processing never imports acquire"
        if target == "devices.transport" or (len(parts) == 3 and parts[0] == "devices"
                                             and parts[2] in {"device", "emulator"}) \
                or target == "devices.emulator":
            return "processing never imports a driver, a transport or an emulator"
    return None


def test_the_walk_sees_lazy_imports_and_the_three_packages() -> None:
    """The walker is not vacuous: it finds a function-level import the code is known to
    have, and every package's modules."""
    g = graph()
    assert {"acquire.session", "devices.base", "processing.load"} <= set(g)
    # the CLI imports its commands' modules inside the command functions
    assert "acquire.importers.tactarray" in g["acquire.cli"]
    assert "devices.registry" in g["devices.factory"]


def test_the_cycle_finder_finds_a_planted_cycle() -> None:
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _find_cycle(edges) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle() -> None:
    g = graph()
    edges = {m: {t for t in ts if not _is_package_init(m, t)} for m, ts in g.items()}
    cycle = _find_cycle(edges)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


@pytest.mark.parametrize("package", PACKAGES)
def test_no_arrow_up_a_layer(package: str) -> None:
    bad = [f"{m} imports {t} ({why})"
           for m, ts in sorted(graph().items()) if m.split(".")[0] == package
           for t in sorted(ts) if (why := _forbidden(m, t))]
    assert not bad, "\n".join(bad)
