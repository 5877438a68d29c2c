"""The package's shape (docs/architecture.md): layers, no import circles, few hidden imports.

Every ``torchrl_gofar`` import in every module (module level or inside a
function; ``if TYPE_CHECKING:`` blocks excepted, they never run) is read from
the source with ``ast``:

* a module imports its own part of the package and lower layers, never a
  higher one (the ranks below);
* no import circle among the package's modules, whatever level the imports
  sit at (a function-level import closes a circle just as well, only later);
* a function-level import of a package module is allowed only where it keeps a
  simulator, Ray or matplotlib out of ``import torchrl_gofar``, says so in a
  comment on its line (or the line above), and there are at most
  :data:`MAX_FUNCTION_LEVEL_IMPORTS` of them;
* a module holds one concept whatever its length: over
  :data:`SOFT_MODULE_LINES` lines it must be listed in :data:`LONG_MODULES`
  with the concept that makes it one; a function stays under
  :data:`MAX_FUNCTION_LINES`.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_gofar"

#: layer rank of each top-level part of the package (lower: more basic)
RANKS = {
    "_atomic": 0,
    "_lazy": 0,  # lazy package attributes (PEP 562) for the __init__ files
    "_machine": 0,  # the CPU and kernel levels, recorded by data and training
    "_plugins": 0,  # import-path plugins (a divergence by package.module:Name)
    "goal_sources": 0,
    "divergences": 0.5,  # the f-divergence API; its numeric checks live inside it
    "networks": 1,
    "tabular": 1,
    "objectives": 2,
    "envs": 2,
    "_ray": 2,
    "evaluation": 3,
    "data": 3,
    "training": 5,
    "online": 5.5,  # online DDPG+HER: trains through training's UpdateStep
    "planning": 6,
    "reports": 6,
    "tune": 6,
    "__init__": 7,
}

#: the most function-level imports of package modules the package may hold
MAX_FUNCTION_LEVEL_IMPORTS = 10
#: what a function-level import may keep out of ``import torchrl_gofar`` (its comment names one)
LAZY_REASONS = ("mujoco", "simulator", "gymnasium", "dm_control", "ogbench", "ray", "matplotlib")

#: a module longer than this must say which one concept it holds
SOFT_MODULE_LINES = 1000
#: modules over the soft ceiling, each with the concept that makes it one module
LONG_MODULES: dict[str, str] = {
    "data/dataset.py": "one concept: the dataset type, its layout checks, builders, on-disk "
    "format, atomic save and checked load, concatenation and mixtures (each a method of "
    "EpisodicDataset; split, they imported each other in a circle)",
}
MAX_FUNCTION_LINES = 80


@dataclass(frozen=True)
class Import:
    module: str  # importing module, dotted
    target: str  # imported package module, dotted (a package is its __init__)
    function_level: bool
    line: int
    comment: str  # the comment on the import's line or the line above


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str) -> str | None:
    """The package module that ``import name`` runs last (the longest existing prefix)."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in MODULES:
            return ".".join(parts)
        parts.pop()
    return None


def _comment(lines: list[str], lineno: int) -> str:
    here = lines[lineno - 1]
    above = lines[lineno - 2].strip() if lineno >= 2 else ""
    return (here.split("#", 1)[1] if "#" in here else "") + (
        above[1:] if above.startswith("#") else ""
    )


def _imports_of(module: str, path: Path) -> list[Import]:
    text = path.read_text()
    lines = text.splitlines()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue  # never executed
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            names: list[str] = []
            if isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join(up + ([child.module] if child.module else []))
                names = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                    for a in child.names
                ]
            elif isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            for name in names:
                target = _resolve(name) if name.startswith("torchrl_gofar") else None
                if target and target != module:
                    found.append(
                        Import(module, target, inner, child.lineno, _comment(lines, child.lineno))
                    )
            visit(child, inner)

    visit(ast.parse(text), False)
    return found


IMPORTS = [i for m, p in MODULES.items() for i in _imports_of(m, p)]


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_part_of_the_package_has_a_layer():
    parts = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()}
    parts = {p for p in parts if not p.startswith(("__pycache__", ".")) and p != "configs"}
    parts.add("__init__")
    assert parts == set(RANKS), (sorted(parts - set(RANKS)), sorted(set(RANKS) - parts))


def test_layers_import_downward_only():
    violations = []
    for imp in IMPORTS:
        part, target = _part(imp.module), _part(imp.target)
        if part == "configs" or target == part:
            continue
        if RANKS[target] > RANKS[part] or (RANKS[target] == RANKS[part] and RANKS[part] > 0):
            violations.append(f"{imp.module}:{imp.line} imports {imp.target}")
    assert not violations, violations


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return found


def test_the_circle_finder_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles_module_or_function_level():
    edges: dict[str, set[str]] = {}
    for imp in IMPORTS:
        edges.setdefault(imp.module, set()).add(imp.target)
    assert _circles(edges) == []


def test_function_level_imports_are_few_and_each_says_what_it_keeps_out():
    lazy = [i for i in IMPORTS if i.function_level]
    statements = {(i.module, i.line) for i in lazy}
    unexplained = [
        f"{i.module}:{i.line} {i.target}"
        for i in lazy
        if not any(reason in i.comment.lower() for reason in LAZY_REASONS)
    ]
    assert not unexplained, unexplained
    assert len(statements) <= MAX_FUNCTION_LEVEL_IMPORTS, sorted(statements)


def test_import_torchrl_gofar_loads_no_simulator_ray_or_matplotlib():
    """Beyond what TorchRL itself loads (``torchrl.envs`` imports mujoco, ``torchrl.data`` ray)."""
    import subprocess
    import sys

    heavy = "('mujoco', 'gymnasium_robotics', 'dm_control', 'ogbench', 'ray', 'matplotlib')"
    code = (
        "import sys\n"
        "import torchrl.data, torchrl.envs, torchrl.objectives\n"
        "before = set(sys.modules)\n"
        "import torchrl_gofar, torchrl_gofar.training, torchrl_gofar.data, torchrl_gofar.envs\n"
        "import torchrl_gofar.reports, torchrl_gofar.tune\n"
        f"print(sorted(m for m in set(sys.modules) - before if m.startswith({heavy})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    first = node.body[0]
    has_doc = isinstance(first, ast.Expr) and isinstance(
        getattr(first, "value", None), ast.Constant
    )
    start = first.end_lineno + 1 if has_doc and isinstance(first.value.value, str) else node.lineno
    return node.end_lineno - start + 1


def test_long_modules_name_their_one_concept_and_functions_stay_small():
    too_long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        rel = str(path.relative_to(PACKAGE))
        if text.count("\n") > SOFT_MODULE_LINES and rel not in LONG_MODULES:
            too_long.append(f"{rel}: {text.count(chr(10))} lines, not in LONG_MODULES")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if _body_lines(node) > MAX_FUNCTION_LINES:
                    too_long.append(f"{rel}:{node.lineno} {node.name}")
    stale = [m for m in LONG_MODULES if not (PACKAGE / m).exists()]
    assert not too_long and not stale, (too_long, stale)


def test_no_lazily_exported_name_is_also_a_submodule_name():
    # importing package.x binds the attribute ``x`` of the package to the submodule, so a
    # function exported under the same name (``torchrl_gofar.data.collect`` was one) turns
    # into the module for every later ``from package import x``, depending on import order
    clashes = []
    for init in sorted(PACKAGE.rglob("__init__.py")):
        tree = ast.parse(init.read_text())
        exported: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets
            ):
                exported |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
        submodules = {p.stem for p in init.parent.glob("*.py")} | {
            p.parent.name for p in init.parent.glob("*/__init__.py")
        }
        clashes += [f"{init.parent.name}.{name}" for name in sorted(exported & submodules)]
    assert not clashes, f"exported names that are also submodules: {clashes}"
