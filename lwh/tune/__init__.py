"""Hyperparameter search on the population engine: the search space (:mod:`~lwh.tune.space`),
the study's storage and name (:mod:`~lwh.tune.study`) and a trial's objective read back from
MLflow (:mod:`~lwh.tune.objective`). ``hydra/sweeper=optuna``
(``hydra_plugins/lwh_optuna_sweeper``) drives them."""
