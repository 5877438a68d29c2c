"""The package's layers import downward only (docs/architecture.md's diagram).

Every ``torchrl_gofar`` import in every module (module level or inside a
function) is read from the source and checked against the layer ranks below:
a module may import its own package and lower layers, never a higher one.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_gofar"

#: layer rank of each top-level part of the package (lower: more basic)
RANKS = {
    "_atomic": 0,
    "_machine": 0,  # the CPU and kernel levels, recorded by data and training
    "_plugins": 0,  # import-path plugins (a divergence by package.module:Name)
    "goal_sources": 0,
    "divergences": 0,
    "divergence_checks": 0,
    "networks": 1,
    "networks_normalizer": 0.5,  # below networks, which re-exports it
    "tabular": 1,
    "objectives": 2,
    "envs": 2,
    "_ray": 2,
    "evaluation": 3,
    "data": 3,
    "online": 4,
    "online_her": 4.5,  # the re-exporting shim of torchrl_gofar.online
    "training": 5,
    "planning": 6,
    "__init__": 7,
}


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "torchrl_gofar" and len(parts) > 1:
                found.add(parts[1])
    return found


def test_every_part_of_the_package_has_a_layer():
    parts = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()}
    parts = {p for p in parts if not p.startswith(("__pycache__", ".")) and p != "configs"}
    assert parts <= set(RANKS), sorted(parts - set(RANKS))


def test_layers_import_downward_only():
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        part = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if part == "configs":
            continue
        for target in _imports(path) - {part}:
            if RANKS[target] > RANKS[part] or (
                RANKS[target] == RANKS[part]
                and {part, target} != {"divergences", "divergence_checks"}
                and RANKS[part] > 0
            ):
                violations.append(f"{path.relative_to(PACKAGE)} imports torchrl_gofar.{target}")
    assert not violations, violations


#: docs/architecture.md's size rule: a module holds one concept, a function one step
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 600, 80


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    first = node.body[0]
    has_doc = isinstance(first, ast.Expr) and isinstance(
        getattr(first, "value", None), ast.Constant
    )
    start = first.end_lineno + 1 if has_doc and isinstance(first.value.value, str) else node.lineno
    return node.end_lineno - start + 1


def test_modules_and_functions_stay_small():
    too_long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        if text.count("\n") > MAX_MODULE_LINES:
            too_long.append(f"{path.relative_to(PACKAGE)}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if _body_lines(node) > MAX_FUNCTION_LINES:
                    too_long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}")
    assert not too_long, too_long
