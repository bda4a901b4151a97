"""The project's import graph, read from the source with ``ast`` (nothing is imported).

What counts as an import of module ``m`` (the rules ``tests/test_import_graph.py`` checks):

* every ``import`` statement in ``m``'s file: at the top, inside functions and classes
  (a lazy import is still a dependency) and under ``try:``; only the body of an
  ``if TYPE_CHECKING:`` block is left out (it never runs);
* ``import a.b.c`` and ``from a.b.c import x`` depend on ``a.b.c`` alone (the longest
  prefix that is a project module). Python runs ``a/__init__.py`` and ``a/b/__init__.py``
  first either way, but that is the parent chain every module has, not something the
  importer needs: ``a/b/__init__.py`` may import the importer without a cycle. Counting it
  would make every ``__init__`` that imports its own submodules a cycle;
* ``from a.b import c`` reads ``c`` off package ``a.b``'s namespace, so it depends on
  ``a.b`` (its ``__init__``), and also on ``a.b.c`` when that is a submodule. So
  ``from lwh.envs import core`` in ``lwh/envs/batch.py`` while ``lwh/envs/__init__.py``
  imports (through ``vector_env``) ``batch`` is a cycle; ``from lwh.envs.core import x``
  or ``import lwh.envs.core as core`` is not;
* relative imports are resolved against ``m``'s package; a name that is no project module
  (``numpy``, ``hydra``, the installed ``hydra_plugins.hydra_joblib_launcher``) is an
  external import, kept by its full dotted name.

A module's package is the module itself when it is a package (its ``__init__``), else its
parent: ``lwh.train`` belongs to ``lwh``, ``lwh.envs`` (``lwh/envs/__init__.py``) to
``lwh.envs``. ``P/__main__.py`` is the exception: what ``python -m P`` runs is a script on
top of everything, which no module imports, so it is a package node of its own (an import
of it would still show at module level).
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Import:
    """One import of a project module: where it is written and what it names."""

    path: Path
    line: int
    target: str


@dataclass(frozen=True)
class ImportGraph:
    """The modules of some top-level packages and what each imports.

    Attributes:
        files: module name -> its file.
        packages: the modules that are packages (an ``__init__.py``).
        edges: module -> {imported project module -> the first such import}.
        external: module -> the names of other distributions' modules it imports.
    """

    files: Mapping[str, Path]
    packages: frozenset[str]
    edges: Mapping[str, Mapping[str, Import]]
    external: Mapping[str, frozenset[str]]

    def package_of(self, module: str) -> str:
        """The module itself if it is a package or a ``__main__`` (a script on top of
        everything: what ``python -m P`` runs, which no module imports), else its parent
        package."""
        if module in self.packages or "." not in module or module.endswith(".__main__"):
            return module
        return module.rsplit(".", 1)[0]

    def package_edges(self) -> dict[str, dict[str, Import]]:
        """Package -> {package it imports from -> the first such import}; within a package
        imports are left out."""
        out: dict[str, dict[str, Import]] = {self.package_of(m): {} for m in self.files}
        for module in sorted(self.edges):
            for target, imp in sorted(self.edges[module].items()):
                src, dst = self.package_of(module), self.package_of(target)
                if src != dst:
                    out[src].setdefault(dst, imp)
        return out

    def reachable(self, module: str) -> set[str]:
        """The project modules that importing ``module`` may run, itself excluded."""
        seen: set[str] = set()
        stack = [module]
        while stack:
            for target in self.edges.get(stack.pop(), {}):
                if target not in seen and target != module:
                    seen.add(target)
                    stack.append(target)
        return seen


def discover(root: Path, tops: Sequence[str]) -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package) for every ``.py`` file under ``root/<top>``.

    A directory without ``__init__.py`` (``hydra_plugins``, a namespace package) is no
    module of its own; its subpackages are.
    """
    found: dict[str, tuple[Path, bool]] = {}
    for top in tops:
        base = root / top
        if not base.is_dir():
            raise FileNotFoundError(f"no package {top!r} under {root}")
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            if "__pycache__" in rel.parts:
                continue
            is_package = rel.name == "__init__"
            parts = rel.parts[:-1] if is_package else rel.parts
            found[".".join(parts)] = (path, is_package)
    return found


def _is_type_checking(test: ast.expr) -> bool:
    """``TYPE_CHECKING`` or ``<anything>.TYPE_CHECKING``."""
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


def _import_nodes(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement, at any depth, except in the body of ``if TYPE_CHECKING:``."""
    stack: list[ast.AST] = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _longest_module(name: str, modules: Mapping[str, object]) -> str | None:
    """The longest prefix of dotted ``name`` that is a module of ``modules``."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in modules:
            return prefix
    return None


def _resolve_base(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` reads from."""
    if node.level == 0:
        return node.module or ""
    package = module if is_package else module.rsplit(".", 1)[0]
    parts = package.split(".")
    if node.level - 1 >= len(parts):
        raise ValueError(f"{module}: relative import beyond the top-level package (level {node.level})")
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join([*parts, node.module] if node.module else parts)


def _targets(module: str, is_package: bool, node: ast.Import | ast.ImportFrom) -> Iterator[str]:
    """The dotted names an import statement depends on, by the rules of this module's
    docstring (submodule candidates of ``from P import name`` included; the caller keeps
    the ones that are modules)."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            yield alias.name
        return
    base = _resolve_base(module, is_package, node)
    yield base
    for alias in node.names:
        if alias.name != "*":
            yield f"{base}.{alias.name}"


def build(root: Path, tops: Sequence[str]) -> ImportGraph:
    """Parse every module under ``root/<top>`` and collect its imports."""
    found = discover(root, tops)
    edges: dict[str, dict[str, Import]] = {}
    external: dict[str, frozenset[str]] = {}
    for module, (path, is_package) in found.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        mine: dict[str, Import] = {}
        theirs: set[str] = set()
        for node in _import_nodes(tree):
            names = list(_targets(module, is_package, node))
            # `from P import name`: the first name is P itself, the rest candidates P.name.
            candidates = names[1:] if isinstance(node, ast.ImportFrom) else []
            required = names[:1] if isinstance(node, ast.ImportFrom) else names
            for name in required:
                target = _longest_module(name, found)
                if target is None:
                    theirs.add(name)
                elif target != module:
                    mine.setdefault(target, Import(path, node.lineno, target))
            for name in candidates:
                if name in found and name != module:
                    mine.setdefault(name, Import(path, node.lineno, name))
        edges[module] = mine
        external[module] = frozenset(theirs)
    packages = frozenset(m for m, (_, is_package) in found.items() if is_package)
    return ImportGraph({m: p for m, (p, _) in found.items()}, packages, edges, external)


def cycles(edges: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted,
    the list sorted: the import cycles of a graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0

    def visit(node: str) -> None:
        nonlocal counter
        index[node] = low[node] = counter
        counter += 1
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(edges.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return sorted(found)


def cycle_path(edges: Mapping[str, Mapping[str, Import]], component: Sequence[str]) -> list[str]:
    """One closed path through a cycle's first member, staying in the component
    (shortest, by breadth-first search): ``[a, b, ..., a]``."""
    members = set(component)
    start = component[0]
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for succ in sorted(edges.get(node, {})):
                if succ not in members:
                    continue
                if succ == start:
                    path = [start, node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return path[::-1] if len(path) > 2 else [start, start]
                if succ not in parent:
                    parent[succ] = node
                    nxt.append(succ)
        frontier = nxt
    raise ValueError(f"{component} is no cycle")


def describe(
    edges: Mapping[str, Mapping[str, Import]], components: Sequence[Sequence[str]], root: Path
) -> str:
    """Each cycle as its members and one closed path, every step with the import making it."""
    lines = []
    for component in components:
        lines.append(f"cycle of {len(component)}: {', '.join(component)}")
        path = cycle_path(edges, component)
        for src, dst in itertools.pairwise(path):
            imp = edges[src][dst]
            lines.append(f"    {src} -> {dst}  ({imp.path.relative_to(root)}:{imp.line}: {imp.target})")
    return "\n".join(lines)
