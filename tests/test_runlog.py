"""A log line about a run reaches that run's log file only; lines about none reach neither."""

from __future__ import annotations

import logging

from lwh.tracking.runlog import RUNS_ATTR, OwnLines, about


def test_each_file_takes_the_lines_about_its_runs(tmp_path):
    a, b, elsewhere = tmp_path / "a", tmp_path / "b", tmp_path / "earlier" / "a"
    logger = logging.getLogger("test_runlog")
    logger.setLevel(logging.INFO)
    logger.propagate = False
    files = {}
    for name, dirs in (("a", [a]), ("b", [b])):
        handler = logging.FileHandler(tmp_path / f"{name}.log")
        handler.addFilter(OwnLines(dirs))
        files[name] = handler
        logger.addHandler(handler)
    files["a"].filters[0].add(elsewhere)  # a resumes a run in another directory
    try:
        logger.info("about a", extra=about(a))
        logger.info("about a's earlier directory", extra=about(elsewhere))
        logger.info("about both", extra=about(a, None, b))
        logger.info("about none")
        logger.info("about another run", extra=about(tmp_path / "c"))
    finally:
        for handler in files.values():
            logger.removeHandler(handler)
            handler.close()
    assert (tmp_path / "a.log").read_text().splitlines() == [
        "about a",
        "about a's earlier directory",
        "about both",
    ]
    assert (tmp_path / "b.log").read_text().splitlines() == ["about both"]
    assert about(tmp_path / "x" / ".." / "a") == {RUNS_ATTR: (str(a),)}  # one spelling per directory
