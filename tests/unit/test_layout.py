"""The house keeps its shape: one job per module, so no module over 500 lines, no function over 80, the
Trainer under 350, and imports that run one way (no circle among sacpipe's modules; imports under
TYPE_CHECKING aside, imports inside functions counted)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "sacpipe"


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        found[name.removesuffix(".__init__")] = path
    return found


def imports(path: Path, known: set[str]) -> set[str]:
    """The sacpipe modules ``path`` imports (anywhere in it but under ``if TYPE_CHECKING:``)."""
    tree = ast.parse(path.read_text())
    hidden = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for n in ast.walk(node)
    }
    found = set()
    for node in ast.walk(tree):
        if id(node) in hidden:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sacpipe"):
            targets = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
        elif isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names if alias.name.startswith("sacpipe")]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target:
                found.add(target)
    return found


def test_no_module_over_500_lines_no_function_over_80_and_the_trainer_under_350():
    too_long = []
    for name, path in modules().items():
        source = path.read_text()
        if source.count("\n") > 500:
            too_long.append(f"{name}: {source.count(chr(10))} lines")
        for node in ast.walk(ast.parse(source)):
            length = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and length > 80:
                too_long.append(f"{name}.{node.name}: {length} lines")
            if isinstance(node, ast.ClassDef) and node.name == "Trainer" and length >= 350:
                too_long.append(f"{name}.Trainer: {length} lines")
    assert not too_long


def test_no_import_circle_among_the_modules():
    found = modules()
    graph = {name: imports(path, set(found)) - {name} for name, path in found.items()}
    circles = []

    def visit(name: str, trail: list[str]) -> None:
        for target in sorted(graph[name]):
            if target in trail:
                circles.append(" -> ".join([*trail[trail.index(target) :], target]))
            elif target not in done:
                visit(target, [*trail, target])
        done.add(name)

    done: set[str] = set()
    for name in sorted(graph):
        if name not in done:
            visit(name, [name])
    assert not circles, circles[:5]


@pytest.mark.parametrize("module", ["sacpipe.messages", "sacpipe.signals"])
def test_the_helpers_at_the_bottom_import_nothing_of_sacpipe(module: str):
    assert not imports(modules()[module], set(modules())) - {module}
