"""Population-based training by truncation selection (Jaderberg et al. 2017), within a
population: every ``pbt.interval`` env steps, at the evaluation then due, the members in the
bottom ``pbt.quantile`` by ``pbt.metric`` each take the weights, the optimizer state and the
settings of a member drawn from the top quantile (one that scored strictly higher) and
multiply each setting of ``pbt.perturb`` by a factor drawn from ``pbt.factors``.

The draws come from ``numpy.random.default_rng([pbt.seed, interval number])``, so a resumed
population makes the same choices. Each copy is a member's lineage entry: the step, whom it
copied (that member's run directory's name and MLflow run id), both scores and its new
settings. The lineage is in its checkpoint, its run's tag ``pbt.lineage`` (JSON) and its
log; every member's settings are logged at each interval as ``pbt/sigma_h``, ``pbt/beta``,
``pbt/lr`` and ``pbt/entropy_coef``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence

import numpy as np

from lwh.config import PBT_SETTINGS, pbt_perturbations
from lwh.tracking.runlog import about
from lwh.tracking.tags import LINEAGE_TAG
from lwh.train.loop import Hook, LoopState

log = logging.getLogger(__name__)


def truncation(values: Sequence[float], quantile: float, rng: np.random.Generator) -> list[tuple[int, int]]:
    """``(loser, winner)`` pairs: each member of the bottom ``quantile`` (at least one, by
    value, ties by position) with a member drawn from the top ``quantile`` that scored
    strictly higher (none: it stays)."""
    k = len(values)
    n = max(1, int(k * quantile))
    if k < 2:
        return []
    order = sorted(range(k), key=lambda i: (values[i], i))
    bottom, top = order[:n], order[-n:]
    pairs = []
    for loser in bottom:
        winner = top[int(rng.integers(n))]
        if values[winner] > values[loser]:
            pairs.append((loser, winner))
    return pairs


def _lineage_tag(lineage: list[dict]) -> str:
    for start in range(len(lineage)):
        text = json.dumps(lineage[start:])
        if len(text) <= 5000:
            return text
    return "[]"


class Exploit(Hook):
    """The PBT step (see the module's docstring); nothing when ``pbt.interval`` is 0."""

    needs = {"before_iteration": frozenset({"evaluated", "evaluated_at", "members"})}

    def on_start(self, st: LoopState) -> None:
        p = st.s.pbt
        self.interval = int(p.interval)
        if not self.interval:
            return
        self.quantile, self.metric, self.seed = float(p.quantile), str(p.metric), int(p.seed)
        self.perturb, self.factors = pbt_perturbations(p)
        # The intervals acted on before (a resume): those of the evaluations made, the last
        # one eval.every before the one due (a checkpoint at an evaluation's step is written
        # before that evaluation, and so before its PBT step).
        self.done = max(0, (st.due["eval"] - st.s.eval_every) // self.interval)

    def before_iteration(self, st: LoopState) -> None:
        if not self.interval or st.evaluated is None:
            return
        n = st.evaluated_at // self.interval
        if n <= self.done:
            return
        self.done = n
        at = st.evaluated_at
        values = [float(ev.get(self.metric, float("nan"))) for ev in st.evaluated]
        values = [v if v == v else -float("inf") for v in values]  # NaN: the worst
        rng = np.random.default_rng([self.seed, n])
        runner = st.runner
        for loser, winner in truncation(values, self.quantile, rng):
            settings = runner.member_settings(winner)
            for key in self.perturb:
                factor = self.factors[int(rng.integers(len(self.factors)))]
                settings[key] = max(settings[key] * factor, PBT_SETTINGS[key])
            runner.copy_member(winner, loser)
            runner.set_member_settings(loser, **settings)
            m, w = st.members[loser], st.members[winner]
            entry = {
                "step": at,
                "copied": w.run_dir.name,  # its run directory (names may repeat in a population)
                "copied_run": w.tracker.run_id,
                "score": values[loser],
                "copied_score": values[winner],
                "settings": settings,
            }
            m.lineage.append(entry)
            log.info(
                "%s (%s): at step %d (%s %g) takes the weights of %s (%g); settings now %s",
                m.name, m.run_dir.name, at, self.metric, values[loser], w.run_dir.name, values[winner],
                json.dumps(settings),
                extra=about(m.run_dir),
            )  # fmt: skip
            try:
                m.tracker.set_tags({LINEAGE_TAG: _lineage_tag(m.lineage)})
            except Exception as err:  # a tracking outage: the checkpoint keeps the lineage
                log.warning("%s: could not write its lineage tag (%s)", m.name, err, extra=about(m.run_dir))
        for k, m in enumerate(st.members):
            m.tracker.log_metrics({f"pbt/{key}": v for key, v in runner.member_settings(k).items()}, at)
