"""Analysis of the project's MLflow runs: the paper's tables and figures, with provenance.

load -> compute -> plot (STYLE.md lesson 8), with a tidy DataFrame between load and compute
and arrays of stated shape between compute and plot:

- :mod:`analysis.load`: MLflow experiments (sqlite or a server) -> :class:`~analysis.load.Dataset`
  (tidy tables: runs, params, tags, metric histories; curves on a common grid);
  :mod:`analysis.export` writes one to a file and reads it back.
- compute: :mod:`analysis.cells` (runs -> cells of one config, its seeds), :mod:`analysis.stats`
  (mean, IQM, bootstrap intervals, probability of improvement), :mod:`analysis.tables`,
  :mod:`analysis.figures`.
- plot: :mod:`analysis.plots` (matplotlib, the paper's panel layouts; ``(fig, axes)``).
- :mod:`analysis.artifacts`, :mod:`analysis.report` and :mod:`analysis.cli`
  (``python -m analysis``) put them into files.

Param and metric names are the interface: nothing here imports ``lwh.algos`` (``lwh.envs`` and
``lwh.viz`` draw Figs. 5 and 9).
"""
