"""No import cycles, between modules or between packages, and the algorithms' seam free of
Hydra and of the simulator.

The graph is read from the source with ``ast`` (``tests/import_graph.py``; its docstring
has the rules): lazy imports inside functions count, ``if TYPE_CHECKING:`` blocks do not;
``from P import name`` depends on package P's ``__init__`` (and on ``P.name`` if that is a
submodule), while ``import P.m`` and ``from P.m import x`` depend on ``P.m`` alone. That is
what flags ``from lwh.envs import core`` inside ``lwh/envs/batch.py`` (the package
``__init__`` imports ``batch`` through ``vector_env``) and passes ``import lwh.envs.core``.

Packages: a module belongs to its parent package (``lwh.train`` to ``lwh``), a package's
``__init__`` to the package itself; ``P/__main__.py`` is what ``python -m P`` runs, a
script on top of everything that no project module imports (a module that did would show
as a module cycle), so it forms a package node of its own: ``python -m lwh.priors`` may use
``lwh.progress`` and ``lwh.runs.rollout`` while ``lwh.priors`` stays below them. The
package graph is then a DAG, bottom to top: ``lwh.engine`` (the array libraries), ``lwh.envs``,
``lwh.priors``, ``lwh.tracking``;
``lwh.runs`` (run context, rollouts, demonstrations); ``lwh.algos``; the top-level ``lwh``
modules; ``hydra_plugins``, ``experiments``, ``analysis``.
"""

from __future__ import annotations

from pathlib import Path

import import_graph as ig
import pytest

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("lwh", "analysis", "experiments", "hydra_plugins")

SEAM = "lwh.algos.registry"


@pytest.fixture(scope="module")
def graph() -> ig.ImportGraph:
    return ig.build(ROOT, TOPS)


# ----------------------------------------------------------------------------- the project
def test_the_graph_covers_the_project(graph):
    """The walk found the project's modules and their imports, lazy ones included."""
    assert {"lwh", "lwh.train", "lwh.algos.registry", "lwh.envs.core", "lwh.runs.context"} <= set(graph.files)
    assert {"analysis.cli", "experiments.status", "hydra_plugins.lwh_grid_sweeper.grid_sweeper"} <= set(
        graph.files
    )
    assert "hydra_plugins" not in graph.files  # a namespace package, no module of its own
    # lwh/evaluation.py imports lwh.algos inside a function.
    assert "lwh.algos" in graph.edges["lwh.evaluation"]
    # The installed Hydra plugins are not the project's.
    assert (
        "hydra_plugins.hydra_joblib_launcher.config"
        in (graph.external["hydra_plugins.lwh_population_launcher.hydra_launchers"])
    )


def test_no_module_cycles(graph):
    found = ig.cycles(graph.edges)
    assert not found, "import cycles between modules:\n" + ig.describe(graph.edges, found, ROOT)


def test_no_package_cycles(graph):
    edges = graph.package_edges()
    found = ig.cycles(edges)
    assert not found, "import cycles between packages:\n" + ig.describe(edges, found, ROOT)


def test_the_seam_imports_neither_hydra_nor_the_simulator(graph):
    """Importing the registry runs no module of ``lwh.envs`` or ``lwh.priors`` and nothing
    that imports Hydra (third-party ``hydra`` or a Hydra plugin)."""
    runs = {SEAM} | graph.reachable(SEAM)
    env = sorted(m for m in runs if m == "lwh.envs" or m.startswith(("lwh.envs.", "lwh.priors")))
    assert not env, f"{SEAM} imports the simulator or the priors through {env}"
    hydra = {
        m: sorted(e for e in graph.external[m] if e.split(".")[0] in ("hydra", "hydra_plugins"))
        for m in sorted(runs)
    }
    hydra = {m: names for m, names in hydra.items() if names}
    assert not hydra, f"{SEAM} imports Hydra: {hydra}"


def test_the_algorithms_sit_below_the_top_level_modules(graph):
    """No module of lwh.algos, lwh.runs, lwh.envs or lwh.priors imports a top-level
    ``lwh`` module (``lwh.train``, ``lwh.config``, ...), lazily or not (their ``__main__``
    scripts aside)."""
    low = ("lwh.algos", "lwh.runs", "lwh.envs", "lwh.priors")
    up = {
        (m, t)
        for m, targets in graph.edges.items()
        if any(graph.package_of(m) == p or graph.package_of(m).startswith(p + ".") for p in low)
        and not m.endswith(".__main__")
        for t in targets
        if graph.package_of(t) == "lwh"
    }
    assert not up, f"imports of top-level modules from below: {sorted(up)}"


# ----------------------------------------------------------------------------- the rules
def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_a_lazy_cycle_is_found_and_shown(tmp_path):
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "import os\nfrom pkg.b import g\n",
            "pkg/b.py": "def g():\n    from pkg.a import f  # lazy\n    return f\n",
            "pkg/c.py": "from pkg import a\n",
        },
    )
    g = ig.build(tmp_path, ["pkg"])
    assert {m: set(t) for m, t in g.edges.items()} == {
        "pkg": set(),
        "pkg.a": {"pkg.b"},
        "pkg.b": {"pkg.a"},
        "pkg.c": {"pkg", "pkg.a"},
    }
    assert g.external["pkg.a"] == {"os"}
    found = ig.cycles(g.edges)
    assert found == [["pkg.a", "pkg.b"]]
    text = ig.describe(g.edges, found, tmp_path)
    assert text.splitlines() == [
        "cycle of 2: pkg.a, pkg.b",
        "    pkg.a -> pkg.b  (pkg/a.py:2: pkg.b)",
        "    pkg.b -> pkg.a  (pkg/b.py:2: pkg.a)",
    ]


def test_type_checking_imports_are_no_dependency(tmp_path):
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg.b import g\n",
            "pkg/b.py": (
                "import typing\nfrom typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from pkg.a import A\nelse:\n    import json\n"
                "if typing.TYPE_CHECKING:\n    import pkg.a\n"
            ),
        },
    )
    g = ig.build(tmp_path, ["pkg"])
    assert set(g.edges["pkg.b"]) == set()
    assert g.external["pkg.b"] == {"typing", "json"}
    assert ig.cycles(g.edges) == []


def test_from_package_import_goes_through_its_init(tmp_path):
    """The envs case: ``from pkg import core`` in a module that the package ``__init__``
    imports is a cycle; ``import pkg.core as core`` and ``from pkg.core import x`` are not."""
    base = {"pkg/__init__.py": "from pkg.batch import Batch\n", "pkg/core.py": "X = 1\n"}
    cases = [
        ("from pkg import core\n", True),
        ("import pkg.core as core\n", False),
        ("from pkg.core import X\n", False),
    ]
    for i, (line, cyclic) in enumerate(cases):
        root = tmp_path / str(i)
        _write(root, {**base, "pkg/batch.py": line + "class Batch: ...\n"})
        g = ig.build(root, ["pkg"])
        assert (ig.cycles(g.edges) == [["pkg", "pkg.batch"]]) is cyclic, line
        assert "pkg.core" in g.edges["pkg.batch"]


def test_relative_imports_resolve(tmp_path):
    _write(
        tmp_path,
        {
            "top/__init__.py": "from . import sub\n",
            "top/util.py": "",
            "top/sub/__init__.py": "from .x import f\n",
            "top/sub/x.py": "from .. import util\nfrom ..util import *\nfrom . import y\ndef f(): ...\n",
            "top/sub/y.py": "",
        },
    )
    g = ig.build(tmp_path, ["top"])
    assert set(g.edges["top"]) == {"top.sub"}
    assert set(g.edges["top.sub"]) == {"top.sub.x"}
    assert set(g.edges["top.sub.x"]) == {"top", "top.util", "top.sub", "top.sub.y"}
    # top.sub <-> top.sub.x: `from . import y` reads y off top.sub, whose __init__ imports x.
    assert ig.cycles(g.edges) == [["top", "top.sub", "top.sub.x"]]


def test_package_cycles_without_module_cycles(tmp_path):
    """p.q.a -> p.r.b and p.r.c -> p.q.d: no module cycle, but p.q and p.r need each other.
    ``p/q/__main__.py`` importing a top-level module of ``p`` makes no package cycle."""
    _write(
        tmp_path,
        {
            "p/__init__.py": "",
            "p/top.py": "import p.q.a\n",
            "p/q/__init__.py": "",
            "p/q/a.py": "from p.r.b import B\n",
            "p/q/d.py": "",
            "p/q/__main__.py": "from p.top import run\n",
            "p/r/__init__.py": "",
            "p/r/b.py": "B = 1\n",
            "p/r/c.py": "import p.q.d\n",
        },
    )
    g = ig.build(tmp_path, ["p"])
    assert ig.cycles(g.edges) == []
    assert g.package_of("p.top") == "p"
    assert g.package_of("p.q") == "p.q"
    assert g.package_of("p.q.a") == "p.q"
    assert g.package_of("p.q.__main__") == "p.q.__main__"
    edges = g.package_edges()
    assert {k: set(v) for k, v in edges.items()} == {
        "p": {"p.q"},
        "p.q": {"p.r"},
        "p.q.__main__": {"p"},
        "p.r": {"p.q"},
    }
    found = ig.cycles(edges)
    assert found == [["p.q", "p.r"]]
    assert ig.describe(edges, found, tmp_path).splitlines() == [
        "cycle of 2: p.q, p.r",
        "    p.q -> p.r  (p/q/a.py:1: p.r.b)",
        "    p.r -> p.q  (p/r/c.py:1: p.q.d)",
    ]


def test_reachable_is_transitive(tmp_path):
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "import pkg.b\n",
            "pkg/b.py": "def f():\n    import pkg.c\n",
            "pkg/c.py": "import hydra\n",
            "pkg/d.py": "import pkg.a\n",
        },
    )
    g = ig.build(tmp_path, ["pkg"])
    assert g.reachable("pkg.a") == {"pkg.b", "pkg.c"}
    assert g.reachable("pkg.c") == set()
    assert g.external["pkg.c"] == {"hydra"}


def test_a_missing_top_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no package 'nope'"):
        ig.build(tmp_path, ["nope"])
