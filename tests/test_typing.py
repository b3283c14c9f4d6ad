"""Every public function of the package has type hints (DESIGN.md's conventions).

The check reads the source with ``ast`` and imports nothing, so it also covers code that the other
tests never run. A public function is a module-level function or a method of a class (properties
included) whose name does not start with ``_``, plus ``__init__`` and ``__call__``; functions
nested in functions are private to them and not checked.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

SOURCE = Path(__file__).resolve().parents[1] / "src" / "lyapunav"

Function = ast.FunctionDef | ast.AsyncFunctionDef

#: Dunder methods that are part of a class's public interface.
PUBLIC_DUNDERS = frozenset({"__init__", "__call__"})


def _is_public(name: str) -> bool:
    return not name.startswith("_") or name in PUBLIC_DUNDERS


def _public_functions(tree: ast.Module) -> Iterator[tuple[Function, bool]]:
    """The public module-level functions and the public methods of public classes (nested ones
    too), each with whether it is a method (its first parameter is ``self`` or ``cls`` then,
    unless it is static). A private class (``_Loop``) is a module's inner workings."""
    stack: list[tuple[ast.AST, bool]] = [(node, False) for node in tree.body]
    while stack:
        node, in_class = stack.pop()
        if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            stack += [(child, True) for child in node.body]
        elif isinstance(node, Function) and _is_public(node.name):
            yield node, in_class


def _is_static(function: Function) -> bool:
    return any(
        isinstance(decorator, ast.Name) and decorator.id == "staticmethod"
        for decorator in function.decorator_list
    )


def missing_annotations(function: Function, method: bool) -> list[str]:
    """What of ``function``'s signature lacks a hint: "parameter x" for each parameter (``self``
    and ``cls`` of a method excepted), then "return" (``__init__`` excepted)."""
    arguments = function.args
    positional = arguments.posonlyargs + arguments.args
    if method and not _is_static(function) and positional:
        positional = positional[1:]
    parameters = positional + arguments.kwonlyargs
    parameters += [arg for arg in (arguments.vararg, arguments.kwarg) if arg is not None]
    missing = [f"parameter {arg.arg}" for arg in parameters if arg.annotation is None]
    if function.returns is None and function.name != "__init__":
        missing.append("return")
    return missing


def unannotated(source: str, where: str) -> list[str]:
    """One line per public function of ``source`` that lacks a hint, for example
    ``"src/lyapunav/x.py:12 f: parameter y, return"``."""
    tree = ast.parse(source, filename=where)
    found = []
    for function, method in _public_functions(tree):
        missing = missing_annotations(function, method)
        if missing:
            found.append((function.lineno, f"{function.name}: {', '.join(missing)}"))
    return [f"{where}:{line} {text}" for line, text in sorted(found)]


def test_the_checker_flags_an_unannotated_function():
    source = """
def f(x, y: int, *args, z=1, **kwargs):
    def nested(a):
        return a
    return nested(x)


def g(x: int) -> int:
    return x


def _private(x):
    return x


class Thing:
    def __init__(self, size):
        self.size = size

    def __call__(self, x: int) -> int:
        return x

    @property
    def area(self):
        return self.size**2

    @staticmethod
    def make(size) -> Thing:
        return Thing(size)

    @classmethod
    def empty(cls) -> Thing:
        return cls(0)

    def __repr__(self):
        return "Thing"
"""
    assert unannotated(source, "x.py") == [
        "x.py:2 f: parameter x, parameter z, parameter args, parameter kwargs, return",
        "x.py:17 __init__: parameter size",
        "x.py:24 area: return",
        "x.py:28 make: parameter size",
    ]


def test_every_public_function_has_type_hints():
    found = []
    for path in sorted(SOURCE.rglob("*.py")):
        where = str(path.relative_to(SOURCE.parents[1]))
        found += unannotated(path.read_text(encoding="utf-8"), where)
    assert not found, f"{len(found)} public functions lack type hints:\n" + "\n".join(found)
