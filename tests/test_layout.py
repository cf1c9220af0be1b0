"""The house rules that code can check: module and function sizes, no upward import cycle."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src" / "feedbackopt"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100
#: known exceptions, each with the reason it is still there; the test fails when one is fixed
#: (remove it here then) so that the list only shrinks
KNOWN_OVER: dict[str, str] = {
}


def _sizes() -> dict[str, int]:
    over = {}
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        rel = path.relative_to(SRC.parent).as_posix()
        n = len(text.splitlines())
        if n > MAX_MODULE_LINES:
            over[rel] = n
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    over[f"{rel}:{node.name}"] = length
    return over


def test_no_module_over_600_lines_and_no_function_over_100() -> None:
    over = _sizes()
    new = {k: v for k, v in over.items() if k not in KNOWN_OVER}
    assert not new, f"over {MAX_MODULE_LINES} lines (modules) or {MAX_FUNCTION_LINES} (functions): {new}"
    fixed = [k for k in KNOWN_OVER if k not in over]
    assert not fixed, f"no longer over the limit, remove from KNOWN_OVER: {fixed}"


def _imports(path: Path, *, top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = set()
    for node in nodes:
        if isinstance(node, ast.If) and top_level_only:  # if TYPE_CHECKING: ...
            nodes.extend(node.body)
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module.lstrip("."))
    return found


def test_plotting_imports_nothing_of_the_result_module() -> None:
    """Plotting reads runs (a protocol); Result.plot calls plotting, never the reverse."""
    assert "result" not in _imports(SRC / "plotting.py", top_level_only=False)
    assert "simulate" not in _imports(SRC / "plotting.py", top_level_only=False)
    assert "plotting" not in _imports(SRC / "result.py", top_level_only=True)  # lazily only


def test_the_qp_layer_imports_nothing_above_it() -> None:
    """feedbackopt._qp is the bottom floor: no sets, problems, controllers, plants."""
    above = {"sets", "problem", "controllers", "plants", "simulate", "result", "grid"}
    for path in (SRC / "_qp").glob("*.py"):
        mods = {m.split(".")[0] for m in _imports(path, top_level_only=False)}
        assert not mods & above, f"{path.name} imports {mods & above}"
