"""The package's import layout follows DESIGN.md: no circles, no private names across modules, no
imports inside functions except of optional dependencies.

The checks read the source with ``ast`` and import nothing, so they also hold for code paths that
the other tests never run.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "lyapunav"
SOURCE = Path(__file__).resolve().parents[1] / "src" / PACKAGE

#: Third-party packages that may be missing or are heavy and needed by one feature only; a function
#: may import these where it needs them, so that the rest of the package works without them.
OPTIONAL_DEPENDENCIES = frozenset(
    {"tensorboardX", "playwright", "stable_baselines3", "torch", "onnx", "onnxruntime", "ray"}
)


@dataclass(frozen=True)
class Import:
    """One import statement's target inside the package, and where the statement is."""

    source: str  # the importing module
    target: str  # the imported lyapunav module
    names: tuple[str, ...]  # the names taken from ``target`` by ``from target import ...``
    location: str  # "src/lyapunav/x.py:12"
    in_function: bool


def _module_name(path: Path) -> str:
    parts = path.relative_to(SOURCE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path for path in sorted(SOURCE.rglob("*.py"))}


MODULES = _modules()


def _location(path: Path, node: ast.AST) -> str:
    return f"{path.relative_to(SOURCE.parents[1])}:{node.lineno}"


def _absolute(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module named by ``from <node.module> import ...``, relative ones resolved."""
    if not node.level:
        return node.module or ""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


class _Visitor(ast.NodeVisitor):
    """Collects every import statement of one file, noting whether it runs inside a function."""

    def __init__(self, module: str, path: Path) -> None:
        self.module, self.path = module, path
        self.depth = 0
        self.imports: list[Import] = []
        self.function_imports: list[tuple[str, str]] = []  # (location, imported top-level name)

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def _add(self, target: str, names: tuple[str, ...], node: ast.AST) -> None:
        where = _location(self.path, node)
        self.imports.append(Import(self.module, target, names, where, self.depth > 0))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if self.depth:
                self.function_imports.append((_location(self.path, node), alias.name))
            if alias.name.split(".")[0] == PACKAGE:
                self._add(alias.name, (), node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        target = _absolute(self.module, self.path, node)
        if self.depth:
            self.function_imports.append((_location(self.path, node), target))
        if target.split(".")[0] != PACKAGE:
            return
        names = []
        for alias in node.names:
            if f"{target}.{alias.name}" in MODULES:  # ``from lyapunav import agent``
                self._add(f"{target}.{alias.name}", (), node)
            else:
                names.append(alias.name)
        if names:
            self._add(target, tuple(names), node)


def _parsed() -> dict[str, tuple[Path, ast.Module, _Visitor]]:
    parsed = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        visitor = _Visitor(module, path)
        visitor.visit(tree)
        parsed[module] = (path, tree, visitor)
    return parsed


PARSED = _parsed()


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _cycles(edges: dict[str, dict[str, str]]) -> list[list[str]]:
    """Every strongly connected group of modules, as one cycle through it (Tarjan, then a walk)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[set[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in edges.get(node, {}):
            if nxt not in index:
                connect(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.add(member)
                if member == node:
                    break
            if len(group) > 1 or node in edges.get(node, {}):
                groups.append(group)

    for node in sorted(edges):
        if node not in index:
            connect(node)

    cycles = []
    for group in groups:
        start = min(group)
        # Breadth-first search for the shortest way back to ``start`` inside the group.
        paths = {start: [start]}
        frontier = [start]
        cycle = None
        while frontier and cycle is None:
            following = []
            for node in frontier:
                for nxt in sorted(edges.get(node, {})):
                    if nxt == start:
                        cycle = paths[node] + [start]
                        break
                    if nxt in group and nxt not in paths:
                        paths[nxt] = paths[node] + [nxt]
                        following.append(nxt)
                if cycle:
                    break
            frontier = following
        cycles.append(cycle or [start])
    return cycles


def test_the_graph_sees_the_whole_package():
    """A sanity check of the reader itself: known modules and known edges are found."""
    assert {"lyapunav", "lyapunav.cli", "lyapunav.plots.analysis"} <= set(MODULES)
    targets = {imp.target for _, _, visitor in PARSED.values() for imp in visitor.imports}
    assert "lyapunav.errors" in targets


def test_no_import_circles():
    edges: dict[str, dict[str, str]] = {}
    for module, (_, _, visitor) in PARSED.items():
        for imp in visitor.imports:
            if imp.target in MODULES and imp.target != module:
                edges.setdefault(module, {}).setdefault(imp.target, imp.location)
    problems = []
    for cycle in _cycles(edges):
        steps = [f"{a} -> {b} ({edges[a][b]})" for a, b in zip(cycle, cycle[1:], strict=False)]
        problems.append("import circle: " + "; ".join(steps))
    assert not problems, "\n".join(problems)


def test_no_private_names_across_modules():
    problems = []
    for module, (path, tree, visitor) in PARSED.items():
        for imp in visitor.imports:
            if imp.target == module:
                continue
            for name in imp.names:
                if _is_private(name):
                    problems.append(f"{imp.location}: imports {imp.target}.{name}, a private name")
        problems += _private_attributes(module, path, tree)
    assert not problems, "\n".join(problems)


def _private_attributes(module: str, path: Path, tree: ast.Module) -> list[str]:
    """Uses of ``alias._name`` where ``alias`` is another lyapunav module bound by an import."""
    bound: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == PACKAGE:
                    if alias.asname:
                        bound[alias.asname] = alias.name
                    else:
                        bound[alias.name.split(".")[0]] = PACKAGE
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(module, path, node)
            for alias in node.names:
                if f"{target}.{alias.name}" in MODULES:
                    bound[alias.asname or alias.name] = f"{target}.{alias.name}"
    problems = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        chain = [node.attr]
        base = node.value
        while isinstance(base, ast.Attribute):
            chain.insert(0, base.attr)
            base = base.value
        if not isinstance(base, ast.Name) or base.id not in bound:
            continue
        owner = bound[base.id]
        for attr in chain[:-1]:  # ``lyapunav.plots.analysis._x``: walk down the submodules
            if f"{owner}.{attr}" not in MODULES:
                break
            owner = f"{owner}.{attr}"
        else:
            if owner != module and _is_private(node.attr):
                where = _location(path, node)
                problems.append(f"{where}: uses {owner}.{node.attr}, a private name")
    return problems


def test_no_imports_inside_functions():
    problems = []
    for _, _, visitor in PARSED.values():
        for where, name in visitor.function_imports:
            if name.split(".")[0] not in OPTIONAL_DEPENDENCIES:
                problems.append(f"{where}: imports {name} inside a function")
    assert not problems, "\n".join(problems)


def test_no_project_history_in_the_code():
    """Docstrings and comments say what and why; issue numbers belong to the tracker and git."""
    files = [path for path in SOURCE.rglob("*") if path.suffix in (".py", ".toml", ".j2")]
    found = [
        f"{path.relative_to(SOURCE.parent)}:{number}: {line.strip()}"
        for path in files
        for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1)
        if re.search(r"\bissues? #?\d+", line, re.IGNORECASE)
    ]
    assert not found, "\n".join(found)


#: The layers of DESIGN.md, lowest first: a module imports only from its own layer or below.
#: A module is in the first layer whose prefix it has; the shared kernel is the modules at the top
#: of the package (the package itself and ``__main__`` are the top, above the command line).
LAYERS = (
    ("kernel", ()),
    ("env", ("lyapunav.env",)),
    ("training", ("lyapunav.training",)),
    ("analysis", ("lyapunav.analysis",)),
    ("guided", ("lyapunav.guided",)),
    ("plots", ("lyapunav.plots",)),
    ("report", ("lyapunav.report",)),
    ("sweeps", ("lyapunav.sweeps",)),
    ("reproduce", ("lyapunav.reproduce",)),
    ("cli", ("lyapunav.cli",)),
    ("package", ("lyapunav.__main__",)),
)
KERNEL = frozenset(
    f"lyapunav.{name}"
    for name in ("errors", "files", "version", "scenario", "dynamics", "networks", "agent")
    + ("policies", "rollout", "collision_checks", "trajectories", "scenario_spec", "markdown")
    + ("sb3", "onnx_graph", "onnx_io", "onnx_export")
)
#: Upward imports that DESIGN.md names: the environment renders its frames with the map drawing.
ALLOWED_UPWARD = frozenset({("lyapunav.env.navigation", "lyapunav.plots.maps")})
MAX_LINES = 500


def layer_of(module: str) -> int:
    """The index in LAYERS of a module's layer; a new top-level module must be named in KERNEL."""
    if module == PACKAGE:
        return len(LAYERS) - 1
    for index, (_, prefixes) in enumerate(LAYERS):
        if any(module == prefix or module.startswith(prefix + ".") for prefix in prefixes):
            return index
    assert module in KERNEL, f"{module} is in no layer of DESIGN.md: add it to LAYERS or KERNEL"
    return 0


def test_every_module_has_a_layer():
    for module in MODULES:
        layer_of(module)
    assert layer_of("lyapunav.rollout") < layer_of("lyapunav.env.navigation")
    assert layer_of("lyapunav.guided.focus") > layer_of("lyapunav.training.run")
    assert layer_of("lyapunav.cli.train") > layer_of("lyapunav.report.build")


def test_no_import_from_a_lower_layer_to_a_higher_one():
    problems = []
    for module, (_, _, visitor) in PARSED.items():
        for imp in visitor.imports:
            if imp.target not in MODULES or (module, imp.target) in ALLOWED_UPWARD:
                continue
            if layer_of(imp.target) > layer_of(module):
                below, above = LAYERS[layer_of(module)][0], LAYERS[layer_of(imp.target)][0]
                problems.append(
                    f"{imp.location}: {module} ({below}) imports {imp.target} ({above})"
                )
    assert not problems, "\n".join(problems)


def test_no_file_over_500_lines():
    lengths = {
        path: len(path.read_text(encoding="utf-8").splitlines()) for path in MODULES.values()
    }
    problems = [
        f"{path.relative_to(SOURCE.parents[1])}: {count} lines"
        for path, count in lengths.items()
        if count > MAX_LINES
    ]
    assert not problems, "\n".join(problems)
