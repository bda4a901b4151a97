"""``hydra/sweeper=optuna``: an Optuna study (ask-and-tell) whose trials are the multirun's
jobs.

Each round asks the study for a batch of trials (``batch_size``), hands their jobs to the
launcher at once (the population launcher trains those that can share a population as one),
reads each trial's objective back from MLflow by its run key (``lwh.tune.objective``: the
mean of the last ``last_k`` points of ``metric``) and tells the study. The study lives in an
RDB (``lwh.tune.study``) and is continued by the same command: trials already told are not
asked again, and trials a killed command left RUNNING are trained again with their own
params, which resumes (or skips) their runs by run key, so no trial trains twice. The study
is an MLflow parent run (tag ``lwh.study_role=parent``); each trial's run is its child, with
the trial's number and, once told, its state and value.
"""

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from hydra_plugins.lwh_grid_sweeper.grid_sweeper import prepare_store_before_jobs, quoted, refuse

log = logging.getLogger(__name__)

#: The samplers and pruners by name, with the options each takes.
SAMPLERS = {"tpe": ("seed", "n_startup_trials"), "random": ("seed",)}
PRUNERS = {
    "none": (),
    "median": ("n_startup_trials", "n_warmup_steps", "interval_steps"),
    "successive_halving": ("min_resource", "reduction_factor", "min_early_stopping_rate"),
}
DIRECTIONS = ("maximize", "minimize")


@dataclass
class OptunaSweeperConf:
    """``hydra.sweeper.*``."""

    _target_: str = "hydra_plugins.lwh_optuna_sweeper.optuna_sweeper.OptunaSweeper"
    #: Trials the study is to have finished (complete, pruned or failed); raise it to go on.
    n_trials: int = 8
    #: Trials asked at once and trained together (null: all that are left, at most 16).
    batch_size: int | None = None
    direction: str = "maximize"
    #: The objective: the mean of the last ``last_k`` points of ``metric`` of the trial's run.
    metric: str = "eval/success_rate"
    last_k: int = 3
    #: ``name`` (tpe, random) and its options (``seed``, ``n_startup_trials``).
    sampler: dict[str, Any] = field(default_factory=lambda: {"name": "tpe", "seed": 0})
    #: ``name`` (none, median, successive_halving) and its options.
    pruner: dict[str, Any] = field(default_factory=lambda: {"name": "none"})
    #: The study's RDB URL (null: optuna.db beside the MLflow sqlite store).
    storage: str | None = None
    #: null: ``<preset>-<digest of the command, the space, the objective, the sampler>``.
    study_name: str | None = None
    #: The preset's name (``sweep.name`` of the trials' runs); set by a preset.
    preset: str | None = None
    #: ``<config key>: {type: float|int|categorical, ...}`` (``lwh.tune.space``).
    params: dict[str, Any] = field(default_factory=dict)


ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="lwh")


def _options(what: str, spec: Any, known: dict[str, tuple[str, ...]]) -> dict[str, Any]:
    """A sampler's or pruner's spec checked against ``known``; a bad one is refused."""
    spec = dict(spec or {})
    name = spec.pop("name", None)
    if name not in known:
        refuse(f"hydra.sweeper.{what}.name={name!r} must be one of {', '.join(known)}")
    unknown = sorted(set(spec) - set(known[name]))
    if unknown:
        allowed = ", ".join(known[name]) or "no options"
        refuse(f"hydra.sweeper.{what}: {name} takes {allowed}, not {', '.join(unknown)}")
    return {"name": name, **spec}


def _plain(node: Any) -> Any:
    """A config node as plain containers (anything else as it is)."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def make_sampler(spec: dict[str, Any]) -> Any:
    """The Optuna sampler ``spec`` names (TPE with the constant liar: batches of trials)."""
    import optuna

    opts = {k: v for k, v in spec.items() if k != "name"}
    if spec["name"] == "random":
        return optuna.samplers.RandomSampler(**opts)
    return optuna.samplers.TPESampler(constant_liar=True, **opts)


class OptunaSweeper(Sweeper):
    """Runs an Optuna study as batches of jobs (see the module's docstring)."""

    def __init__(
        self,
        n_trials: int = 8,
        batch_size: int | None = None,
        direction: str = "maximize",
        metric: str = "eval/success_rate",
        last_k: int = 3,
        sampler: Any = None,
        pruner: Any = None,
        storage: str | None = None,
        study_name: str | None = None,
        preset: str | None = None,
        params: Any = None,
        max_batch_size: int | None = None,
        grids: Any = None,
    ) -> None:
        super().__init__()
        if grids:  # the grid sweeper's keys, where a preset names this sweeper by its _target_
            refuse("hydra.sweeper.grids: a study searches hydra.sweeper.params; it does not run grids")
        if max_batch_size is not None:
            refuse(
                "hydra.sweeper.max_batch_size is the grid sweeper's; give a study hydra.sweeper.batch_size"
            )
        for key, value in (("n_trials", n_trials), ("last_k", last_k), ("batch_size", batch_size)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                refuse(f"hydra.sweeper.{key}={value!r} must be a whole number >= 1")
        if direction not in DIRECTIONS:
            refuse(f"hydra.sweeper.direction={direction!r} must be one of {', '.join(DIRECTIONS)}")
        self.n_trials, self.batch_size, self.direction = n_trials, batch_size, direction
        self.metric, self.last_k = metric, last_k
        self.sampler = _options("sampler", _plain(sampler) or {"name": "tpe", "seed": 0}, SAMPLERS)
        self.pruner = _options("pruner", _plain(pruner) or {"name": "none"}, PRUNERS)
        self.storage, self.study_name, self.preset = storage, study_name, preset
        self.params = _plain(params) or {}
        self.config: DictConfig | None = None
        self.launcher: Launcher | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        """Instantiate the launcher."""
        from hydra.core.plugins import Plugins

        self.hydra_context, self.config = hydra_context, config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    # -- the study ---------------------------------------------------------------------------

    def _checked(self, arguments: list[str]) -> tuple[dict[str, Any], DictConfig]:
        """The search space, checked against the composed config; and that config."""
        from lwh.tune.space import SpaceError, search_space

        assert self.config is not None and self.hydra_context is not None
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        for override in parser.parse_overrides(list(arguments)):
            if override.is_sweep_override():
                refuse(
                    f"{override.input_line}: a study does not sweep over values on the command line; "
                    "put the key in hydra.sweeper.params"
                )
        base = self.hydra_context.config_loader.load_sweep_config(self.config, list(arguments))
        try:
            space = search_space(self.params, base)
        except SpaceError as err:
            refuse(str(err))
        given = {o.split("=", 1)[0].lstrip("+~") for o in arguments}
        both = sorted(given & set(space))
        if both:
            refuse(
                f"{', '.join(both)}: set on the command line and searched (hydra.sweeper.params); drop one"
            )
        if OmegaConf.select(base, "tracking.backend") != "mlflow":
            refuse(
                "hydra/sweeper=optuna reads each trial's result from MLflow: tracking.backend must be mlflow"
            )
        return space, base

    def _study(self, arguments: list[str], space: dict[str, Any], launch_dir: Path, uri: str) -> Any:
        """Create or load the study."""
        import optuna

        from lwh.tune.prune import make_pruner
        from lwh.tune.space import describe
        from lwh.tune.study import default_storage, study_name

        defines = {
            "space": describe(space),
            "objective": [self.metric, self.last_k, self.direction],
            "sampler": self.sampler,
            "pruner": self.pruner,
        }
        self.name = self.study_name or study_name(self.preset, arguments, defines)
        self.storage_url = self.storage or default_storage(uri, launch_dir)
        optuna.logging.set_verbosity(optuna.logging.WARNING)  # the sweeper says what it does
        return optuna.create_study(
            storage=self.storage_url,
            study_name=self.name,
            direction=self.direction,
            sampler=make_sampler(self.sampler),
            pruner=make_pruner(self.pruner),
            load_if_exists=True,
        )

    def sweep(self, arguments: list[str]) -> Any:
        """Run the study until ``n_trials`` trials have finished."""
        from optuna.trial import TrialState

        from hydra_plugins.lwh_population_launcher.sweep_jobs import sweep_job
        from lwh.config import flatten
        from lwh.identity import run_key
        from lwh.sweep import variant
        from lwh.tracking.tags import N_TRIALS_TAG
        from lwh.tracking.uri import resolve_tracking_uri
        from lwh.tune.objective import trial_outcome
        from lwh.tune.space import as_override

        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        space, base = self._checked(arguments)
        launch_dir = Path.cwd()
        uri = resolve_tracking_uri(OmegaConf.select(base, "tracking.tracking_uri"), launch_dir)
        experiment = str(OmegaConf.select(base, "tracking.experiment"))
        prepare_store_before_jobs(self.config)
        study = self._study(arguments, space, launch_dir, uri)
        parent = StudyRun(
            uri, experiment, launch_dir / "mlruns", self.name, self.preset, self._run_params(space)
        )
        parent.client.set_tag(parent.run_id, N_TRIALS_TAG, str(self.n_trials))
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")

        ended = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
        trials = study.get_trials(deepcopy=False)
        done = sum(t.state in ended for t in trials)
        stale = [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
        log.info(
            "Study %s (%s): %d of %d trials done%s",
            self.name,
            self.storage_url,
            done,
            self.n_trials,
            f", {len(stale)} left unfinished by an earlier command: trained again" if stale else "",
        )
        fixed = [a for a in arguments if not a.startswith(("hydra.", "hydra/", "sweep."))]
        record = [
            f"sweep.args={quoted(json.dumps(fixed))}",
            f"sweep.name={quoted(self.preset or '')}",
            f"sweep.variant={quoted(variant(fixed))}",
            f"sweep.study={quoted(self.name)}",
            f"sweep.parent_run={parent.run_id}",
        ]
        if self.pruner["name"] != "none":  # the trials report their evaluations to it
            pruner = {**self.pruner, "metric": self.metric}
            record += [
                f"sweep.storage={quoted(self.storage_url)}",
                f"sweep.pruner={quoted(json.dumps(pruner))}",
            ]
        next_idx = 0
        try:
            while True:
                size = self.batch_size or min(max(self.n_trials - done, len(stale), 1), 16)
                batch = stale[:size]
                stale = stale[size:]
                while len(batch) < size and done + len(batch) + len(stale) < self.n_trials:
                    batch.append(study.ask(fixed_distributions=space))
                if not batch:
                    break
                jobs = [
                    [*arguments, *(as_override(k, t.params[k]) for k in space), *record,
                     f"sweep.cell={quoted(f'trial {t.number}')}", f"sweep.trial={t.number}"]
                    for t in batch
                ]  # fmt: skip
                keys = [
                    run_key(flatten(sweep_job(self.hydra_context, self.config, next_idx + i, job).task_cfg))
                    for i, job in enumerate(jobs)
                ]
                # A trial whose settings another of the batch already has (TPE may ask the same
                # choices twice) is not trained twice: it is told that run's outcome.
                first_of = {key: i for i, key in reversed(list(enumerate(keys)))}
                jobs = [job for i, job in enumerate(jobs) if first_of[keys[i]] == i]
                repeats = [t.number for i, t in enumerate(batch) if first_of[keys[i]] != i]
                log.info(
                    "Trials %s: %d job(s)%s",
                    ", ".join(str(t.number) for t in batch),
                    len(jobs),
                    f" (trials {', '.join(map(str, repeats))} repeat another's settings)" if repeats else "",
                )
                self.validate_batch_is_legal(jobs)
                returns = list(self.launcher.launch(jobs, initial_job_idx=next_idx))
                next_idx += len(jobs)
                failed = 0
                for t, key in zip(batch, keys, strict=True):
                    outcome = trial_outcome(uri, experiment, key, self.metric, self.last_k)
                    state = {"COMPLETE": TrialState.COMPLETE, "PRUNED": TrialState.PRUNED}.get(
                        outcome.state, TrialState.FAIL
                    )
                    if state == TrialState.FAIL:
                        failed += 1
                    study.tell(t.number, outcome.value if state == TrialState.COMPLETE else None, state=state)
                    parent.trial_told(study, t.number, outcome)
                    log.info(
                        "trial %d: %s%s%s",
                        t.number,
                        outcome.state,
                        f" {outcome.value:.4g}" if outcome.value is not None else "",
                        f" ({outcome.why})" if outcome.why else "",
                    )
                done += len(batch)
                if failed == len(batch):
                    first = next((r for r in returns if r.status.name == "FAILED"), None)
                    if first is not None:
                        _ = first.return_value  # every trial failed: raise the first error
                    refuse(f"every trial of the batch failed ({', '.join(str(t.number) for t in batch)})")
        except KeyboardInterrupt:
            parent.end(study, "KILLED")
            raise
        except BaseException:
            parent.end(study, "FAILED")
            raise
        parent.end(study, "FINISHED" if done >= self.n_trials else "KILLED")
        best = _best(study)
        log.info("Study %s: %d trials done; %s", self.name, done, best)
        return best

    def _run_params(self, space: dict[str, Any]) -> dict[str, str]:
        from lwh.tune.space import describe

        return {
            **describe(space),
            "objective": f"mean of the last {self.last_k} {self.metric}",
            "direction": self.direction,
            "sampler": json.dumps(self.sampler, sort_keys=True),
            "pruner": json.dumps(self.pruner, sort_keys=True),
            "storage": self.storage_url,
        }


def _best(study: Any) -> str:
    try:
        trial = study.best_trial
    except ValueError:
        return "no trial completed"
    return f"best: trial {trial.number}, value {trial.value:.4g}, params {json.dumps(trial.params)}"


class StudyRun:
    """The study's MLflow parent run: found by its study name (one per study and experiment),
    or created; its params the space and the objective, its metrics each told value and the
    best so far by trial number, its tags the progress and the best trial."""

    def __init__(
        self,
        uri: str,
        experiment: str,
        artifact_root: Path,
        name: str,
        preset: str | None,
        params: dict[str, str],
    ):
        from lwh.tracking.store import experiment_id, open_store
        from lwh.tracking.tags import STUDY_ROLE_TAG, STUDY_TAG, SWEEP_TAG

        self.client = open_store(uri)
        exp = experiment_id(self.client, experiment, artifact_root)
        found = self.client.search_runs(
            [exp], filter_string=f"tags.`{STUDY_TAG}` = '{name}' and tags.`{STUDY_ROLE_TAG}` = 'parent'"
        )
        if found:
            self.run_id = found[0].info.run_id
            self.client.update_run(self.run_id, status="RUNNING")
        else:
            tags = {STUDY_TAG: name, STUDY_ROLE_TAG: "parent", SWEEP_TAG: preset or ""}
            self.run_id = self.client.create_run(exp, run_name=f"study {name}", tags=tags).info.run_id
            for k, v in params.items():
                self.client.log_param(self.run_id, k, v[:6000])

    def trial_told(self, study: Any, number: int, outcome: Any) -> None:
        """Record a told trial: on the parent, its value and the best so far; on the trial's
        own run (when it belongs to this study), its state and value."""
        from lwh.tracking.tags import (
            BEST_PARAMS_TAG,
            BEST_TRIAL_TAG,
            STUDY_TAG,
            TRIAL_STATE_TAG,
            TRIAL_VALUE_TAG,
        )

        now = int(time.time() * 1000)
        if outcome.value is not None:
            self.client.log_metric(self.run_id, "trial/value", outcome.value, now, number)
        try:
            best = study.best_trial
        except ValueError:
            best = None
        if best is not None:
            self.client.log_metric(self.run_id, "study/best_value", best.value, now, number)
            self.client.set_tag(self.run_id, BEST_TRIAL_TAG, str(best.number))
            self.client.set_tag(self.run_id, BEST_PARAMS_TAG, json.dumps(best.params)[:5000])
        if outcome.run_id is not None:
            run = self.client.get_run(outcome.run_id)
            if run.data.tags.get(STUDY_TAG) == study.study_name:
                self.client.set_tag(outcome.run_id, TRIAL_STATE_TAG, outcome.state)
                if outcome.value is not None:
                    self.client.set_tag(outcome.run_id, TRIAL_VALUE_TAG, repr(outcome.value))

    def end(self, study: Any, status: str) -> None:
        """End the parent run with ``status``, its progress tag set."""
        from optuna.trial import TrialState

        from lwh.tracking.tags import TRIAL_COUNTS_TAG

        counts = {s.name: 0 for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)}
        for t in study.get_trials(deepcopy=False):
            if t.state.name in counts:
                counts[t.state.name] += 1
        self.client.set_tag(self.run_id, TRIAL_COUNTS_TAG, json.dumps(counts))
        self.client.set_terminated(self.run_id, status)
