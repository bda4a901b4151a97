"""Which modules the fast suite (``make test``) leaves out: ``make coverage`` runs it under
coverage.py, then this script reads the data and lists every module of ``lwh/``,
``analysis/``, ``experiments/`` and ``hydra_plugins/`` with the share of its lines that ran.

A module counts as covered when a test imported it *and* ran code inside one of its
functions (a module without functions, or whose functions only have docstrings: when it was
imported). Exits 1, naming them, if any
module is not covered.

    python tests/module_coverage.py [DATA_FILE]   # default: .coverage
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lwh", "analysis", "experiments", "hydra_plugins")


def modules(root: Path = ROOT) -> list[Path]:
    """Every ``.py`` file of the packages, sorted."""
    return sorted(p for pkg in PACKAGES for p in (root / pkg).rglob("*.py"))


def _is_inert(stmt: ast.stmt) -> bool:
    """A docstring, ``pass`` or ``...``: no line that coverage.py can see run."""
    return isinstance(stmt, ast.Pass) or (isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant))


def function_lines(path: Path) -> set[int]:
    """The line numbers of the statements inside the functions of ``path`` (methods included),
    i.e. the lines that run only when a function is called, not at import. Bodies that only
    say what they do (a protocol's or a no-op backend's methods) have none."""
    lines: set[int] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for stmt in node.body:
                if not _is_inert(stmt):
                    lines.update(range(stmt.lineno, (stmt.end_lineno or stmt.lineno) + 1))
    return lines


def report(data_file: Path) -> tuple[list[str], list[str]]:
    """(the table's lines, the modules not covered) from a coverage.py data file."""
    import coverage

    if not data_file.is_file():
        raise FileNotFoundError(f"no coverage data at {data_file}: run `make coverage` first")
    data = coverage.CoverageData(basename=str(data_file))
    data.read()
    measured = {Path(f).resolve(): set(data.lines(f) or ()) for f in data.measured_files()}
    rows, missing = [f"{'module':<58} {'lines run':>9}  status"], []
    for path in modules():
        name = str(path.relative_to(ROOT))
        ran = measured.get(path.resolve())
        body = function_lines(path)
        if not ran:
            status = "NOT IMPORTED"
        elif body and not ran & body:
            status = "imported only"
        else:
            status = "ok"
        rows.append(f"{name:<58} {len(ran or ()):>9}  {status}")
        if status != "ok":
            missing.append(f"{name} ({status})")
    return rows, missing


def main(argv: list[str] | None = None) -> int:
    """Print the table; 1 if a module is not covered."""
    args = sys.argv[1:] if argv is None else argv
    rows, missing = report(Path(args[0]) if args else ROOT / ".coverage")
    print("\n".join(rows))
    if missing:
        print(f"\n{len(missing)} module(s) no fast test exercises: " + ", ".join(missing))
        return 1
    print(f"\nall {len(rows) - 1} modules are exercised by the fast suite")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
