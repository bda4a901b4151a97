"""lwh.identity: run keys (pinned as computed before the module existed), neutral values
declared on config fields, the config diff of resuming and adopting, population keys and
liveness."""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from lwh import identity
from lwh.algos import ALGOS, AlgoSpec, RunContext
from lwh.algos.ddpgfd_config import DDPGfDConfig
from lwh.algos.lwh import LwHConfig
from lwh.algos.pofd import POfDConfig
from lwh.config import ConfigSchema, flatten, register_configs
from lwh.errors import ConfigError
from lwh.identity import (
    MEMBER_FIELDS,
    STALE_S,
    Difference,
    check_resumable,
    config_diff,
    is_alive,
    neutral,
    neutral_fields,
    neutral_values,
    run_key,
)
from lwh.runlock import RunLock
from lwh.train.grouping import MEMBER_KEYS, population_key

ROOT = Path(__file__).resolve().parents[1]
#: PBT's settings (lwh/schema.py, PbtSchema), neutral where it is off.
PBT_OFF = {
    "pbt.interval": 0,
    "pbt.quantile": 0.25,
    "pbt.metric": "eval/success_rate",
    "pbt.perturb": "sigma_h,beta",
    "pbt.factors": "0.8,1.25",
    "pbt.seed": 0,
}
#: The neutral values as lwh.sweep.KEY_NEUTRAL listed them by hand before, and PBT's.
TODAY = {
    "algo.policy_loss": "a2c",
    "algo.ppo_epochs": 4,
    "algo.ppo_clip": 0.2,
    "algo.ppo_normalize_advantages": True,
    "algo.reward_scale": 1.0,
    "algo.learner": "handwritten",
    "algo.compile": True,
    "algo.hidden": "256-256-128-128",
    "algo.activation": "leaky_relu",
    "algo.layer_norm": False,
    "engine.name": "numpy",
    **PBT_OFF,
}
SMALL = {"algo": "lwh", "algo.lr": 0.0001, "seed": 0, "sigma_h": 0.4, "beta": 5e-05}


def composed(overrides: list[str]) -> dict:
    """A job's flattened config, as run.py composes it (conftest points LWH_EXPERIMENTS at
    the presets)."""
    register_configs()
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return flatten(compose("config", overrides=overrides))


# -- run keys -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flat", "key"),
    [
        # Hashes lwh.sweep.run_key gave these before lwh.identity existed.
        (SMALL, "3207f8aefcbd2685"),
        (dict(SMALL, **{"tracking.experiment": "x", "sweep.cell": "seed=0", "train.resume_from": "/r"}),
         "3207f8aefcbd2685"),
        (dict(SMALL, **TODAY), "3207f8aefcbd2685"),
        (dict(SMALL, **{"algo.reward_scale": 1}), "3207f8aefcbd2685"),  # 1 == 1.0: neutral too
        (dict(SMALL, **{"algo.policy_loss": "ppo"}), "bc014538632f245b"),
        ({"algo": "ddpgfd", "algo.hidden": [256, 256], "env.id": None, "seed": 3}, "4e3178f3fcfa25b2"),
        ({}, "44136fa355b3678a"),
    ],
)  # fmt: skip
def test_run_keys_are_the_hashes_of_before(flat, key):
    assert run_key(flat) == key


def test_the_key_leaves_out_tracking_sweep_resume_and_device_only():
    assert identity.KEY_EXCLUDED_PREFIXES == ("tracking.", "sweep.")
    assert identity.KEY_EXCLUDED == ("train.resume_from", "engine.device")
    excluded = ("tracking.uri", "sweep.cell", "train.resume_from", "engine.device")
    assert [identity.is_excluded(k) for k in excluded] == [True] * 4
    assert [identity.is_excluded(k) for k in ("train.total_steps", "seed", "trackingx", "hydra.x")] == [
        False
    ] * 4
    assert run_key(dict(SMALL, **{"algo.reward_scale": 0.01})) != run_key(SMALL)
    assert run_key(dict(SMALL, **{"train.resume_fromx": 1})) != run_key(SMALL)
    # The engine: numpy is neutral (earlier runs keep their keys), torch is another run.
    assert run_key(dict(SMALL, **{"engine.name": "numpy", "engine.device": "cpu"})) == run_key(SMALL)
    assert run_key(dict(SMALL, **{"engine.name": "torch", "engine.device": "cpu"})) != run_key(SMALL)
    torch_cpu = dict(SMALL, **{"engine.name": "torch", "engine.device": "cpu"})
    assert run_key(dict(torch_cpu, **{"engine.device": "cuda:0"})) == run_key(torch_cpu)


def test_identity_imports_no_tracking_hydra_or_torch():
    code = (
        "import sys, lwh.identity\n"
        "heavy = [m for m in ('torch', 'mlflow', 'hydra', 'omegaconf', 'lwh.algos') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)


# -- neutral values -------------------------------------------------------------------------------


def test_the_neutral_values_are_todays_table():
    assert neutral_values() == TODAY
    # Each with its type (the analysis compares their text with MLflow's: "1.0", not "1").
    assert [type(v) for v in neutral_values().values()] == [
        str,
        int,
        float,
        bool,
        float,
        str,
        bool,
        str,
        str,
        bool,
        str,
        int,
        float,
        str,
        str,
        str,
        int,
    ]


def test_each_algorithm_declares_its_own():
    later = {k.removeprefix("algo."): v for k, v in TODAY.items() if k.startswith("algo.")}
    assert neutral_fields(LwHConfig) == later
    assert neutral_fields(POfDConfig()) == later  # inherited with LwHConfig's fields
    assert neutral_fields(DDPGfDConfig) == {}
    assert neutral_fields(ALGOS["a3c"].defaults, "algo.") == {f"algo.{k}": v for k, v in later.items()}
    assert neutral_fields(ConfigSchema) == {"engine.name": "numpy", **PBT_OFF}


def test_a_neutral_field_is_an_ordinary_default():
    @dataclass
    class Train:
        steps: int = 10
        warmup: int = neutral(0)
        clip: float = neutral(1.0, default=0.5)  # a default changed since; the neutral stays

    @dataclass
    class Schema:
        train: Train = dataclasses.field(default_factory=Train)
        beta: float = neutral(0.0)

    assert (Train().warmup, Train().clip) == (0, 0.5)
    assert neutral_fields(Schema) == {"train.warmup": 0, "train.clip": 1.0, "beta": 0.0}
    assert neutral_fields(Schema, "x.") == {"x.train.warmup": 0, "x.train.clip": 1.0, "x.beta": 0.0}


def test_bad_declarations_fail_clearly():
    with pytest.raises(TypeError, match=r"got \[1\] \(list\): use None, a bool, an int, a float or a str"):
        neutral([1])
    with pytest.raises(TypeError, match="'lwh' is not a dataclass"):
        neutral_fields("lwh")


@dataclass
class KnobConfig(LwHConfig):
    """LwH with a setting added after its runs were keyed."""

    name: str = "lwh_knob"
    knob: float = neutral(0.5)


def _with_knob(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = ALGOS["lwh"]
    monkeypatch.setitem(ALGOS, "lwh_knob", AlgoSpec("lwh_knob", KnobConfig(), spec.make, spec.check))


def test_a_key_added_to_an_algorithm_leaves_earlier_run_keys_alone(monkeypatch):
    flat = composed(["+experiment=table1", "algo=lwh", "prior=senavo", "seed=0"])
    assert run_key(flat) == "7caadacc2418ae3b"  # Table I's run, keyed before the knob existed
    _with_knob(monkeypatch)
    assert neutral_values() == {**TODAY, "algo.knob": 0.5}
    assert run_key(dict(flat, **{"algo.knob": 0.5})) == "7caadacc2418ae3b"
    assert run_key(dict(flat, **{"algo.knob": 0.7})) != "7caadacc2418ae3b"
    # Its checkpoint, written before the knob, resumes at the neutral value only.
    check_resumable(flat, dict(flat, **{"algo.knob": 0.5}))
    with pytest.raises(ConfigError, match=r"\(algo.knob: 0.5 -> 0.7\)"):
        check_resumable(flat, dict(flat, **{"algo.knob": 0.7}))
    # Its logged params (without the knob) match the config at the neutral value only.
    from experiments.adopt import differences

    params = {k: str(v) for k, v in flat.items()}
    assert differences(dict(flat, **{"algo.knob": 0.5}), params) == []
    assert differences(dict(flat, **{"algo.knob": 0.7}), params) == ["algo.knob"]


def test_two_neutral_values_for_one_key_are_refused(monkeypatch):
    @dataclass
    class Other(KnobConfig):
        name: str = "lwh_other"
        knob: float = neutral(1.0)

    _with_knob(monkeypatch)
    spec = ALGOS["lwh"]
    monkeypatch.setitem(ALGOS, "lwh_other", AlgoSpec("lwh_other", Other(), spec.make))
    with pytest.raises(
        ValueError,
        match=r"algo.knob is declared neutral at 0.5 by algo=lwh_knob and at 1.0 by algo=lwh_other",
    ):
        neutral_values()


# -- the config diff ------------------------------------------------------------------------------


def _old_differences(flat: dict, params: dict) -> list[str]:
    """experiments.adopt.differences as it was written before lwh.identity."""
    out = []
    for key in sorted(set(flat) | set(params)):
        if key.startswith(("tracking.", "sweep.")) or key == "train.resume_from":
            continue
        if key not in params:
            if flat[key] is not None and not (key in TODAY and flat[key] == TODAY[key]):
                out.append(key)
        elif key not in flat or str(flat[key]) != params[key]:
            out.append(key)
    return out


def test_adopts_differences_are_as_before():
    from experiments.adopt import differences

    # Every combination of: a plain key, a null-default key, a neutral key and an excluded
    # key, each absent or at one of a few values, in the config and in the logged params.
    plain = [None, 1, 2.0, "x"]
    nulls = [None, "a"]
    reward = [1.0, 1, 0.5]  # the neutral key's values (it is never null: its field is a float)
    texts = [None, "1", "2.0", "x", "None", "1.0", "0.5", "a"]
    cases = 0
    for p, n, r, t in itertools.product([*plain, "absent"], [*nulls, "absent"], [*reward, "absent"], texts):
        flat = {"algo.lr": p, "env.id": n, "algo.reward_scale": r, "tracking.experiment": "e"}
        flat = {k: v for k, v in flat.items() if v != "absent"}
        for logged in itertools.combinations(["algo.lr", "env.id", "algo.reward_scale", "sweep.cell"], 2):
            params = {k: t for k in logged if t is not None}
            assert differences(flat, params) == _old_differences(flat, params), (flat, params)
            cases += 1
    assert cases == 5 * 3 * 4 * 8 * 6


def test_config_diff_cases():
    neutrals = {"n": 4}
    assert config_diff({"a": 1, "b": 2}, {"a": 1, "b": 3}, neutrals=neutrals) == [Difference("b", 2, 3)]
    # A key the record lacks: its neutral value there, else None.
    assert config_diff({}, {"n": 4, "z": None}, neutrals=neutrals) == []
    assert config_diff({}, {"n": 5, "z": 0}, neutrals=neutrals) == [
        Difference("n", 4, 5),
        Difference("z", None, 0),
    ]
    # A key the config lacks: None there.
    assert config_diff({"gone": None, "old": 1}, {}, neutrals=neutrals) == [Difference("old", 1, None)]
    assert (
        config_diff({"a": 1, "t.x": 1}, {"a": 2, "t.x": 2}, ignore_keys=["a"], ignore_prefixes=("t.",)) == []
    )
    # As MLflow logs them: the config's values as text; a logged param the config lacks differs.
    text = config_diff({"lr": "0.0001", "on": "True", "gone": "None"}, {"lr": 1e-4, "on": True}, as_text=True)
    assert text == [Difference("gone", "None", None)]
    assert config_diff({"lr": "0.0001"}, {"lr": 0.0002}, as_text=True) == [Difference("lr", "0.0001", 0.0002)]


def test_config_diff_uses_the_declared_neutral_values_by_default():
    assert config_diff({}, dict(SMALL, **TODAY), ignore_keys=SMALL) == []
    assert config_diff({}, {"algo.ppo_epochs": 8}) == [Difference("algo.ppo_epochs", 4, 8)]


# -- resuming -------------------------------------------------------------------------------------


def test_check_resumable_cases():
    saved = {
        "seed": 1,
        "train.total_steps": 100,
        "tracking.experiment": "a",
        "sweep.cell": "x",
        "env.id": None,
    }
    check_resumable(saved, saved)
    # What may change between a run and its resumption, and any sweep.* setting.
    check_resumable(saved, dict(saved, **{"train.total_steps": 200, "train.resume_from": "/r"}))
    check_resumable(saved, dict(saved, **{"tracking.flush_every_s": 5.0, "sweep.cell": "y", "sweep.new": 1}))
    # Tracking settings only in a sweep's resume (what the run key leaves out).
    moved = dict(saved, **{"tracking.experiment": "b"})
    with pytest.raises(
        ConfigError,
        match=r"^cannot resume: the config differs from the checkpoint's "
        r"\(tracking.experiment: 'a' -> 'b'\)$",
    ):
        check_resumable(saved, moved)
    check_resumable(saved, moved, sweep=True)
    # A key the checkpoint lacks: its neutral value, else None; a key the config lacks: None.
    check_resumable(saved, dict(saved, **TODAY, **{"train.new": None}))
    with pytest.raises(ConfigError, match=r"\(algo.policy_loss: 'a2c' -> 'ppo', train.new: None -> 3\)$"):
        check_resumable(saved, dict(saved, **{"algo.policy_loss": "ppo", "train.new": 3}))
    check_resumable(dict(saved, **{"train.gone": None}), saved)
    with pytest.raises(ConfigError, match=r"\(train.gone: 5 -> None\)$"):
        check_resumable(dict(saved, **{"train.gone": 5}), saved)


def test_check_resumable_names_five_keys_sorted():
    saved = {f"k{i}": i for i in range(7)}
    with pytest.raises(ConfigError) as err:
        check_resumable(saved, {k: v + 1 for k, v in saved.items()})
    assert str(err.value) == (
        "cannot resume: the config differs from the checkpoint's "
        "(k0: 0 -> 1, k1: 1 -> 2, k2: 2 -> 3, k3: 3 -> 4, k4: 4 -> 5)"
    )


def test_a_checkpoint_from_before_the_ppo_settings_resumes():
    now = composed(["algo=pofd", "prior=naive"])
    saved = {k: v for k, v in now.items() if not k.startswith("algo.ppo") and k != "algo.policy_loss"}
    check_resumable(saved, now)
    with pytest.raises(ConfigError, match=r"\(algo.policy_loss: 'a2c' -> 'ppo'\)"):
        check_resumable(saved, dict(now, **{"algo.policy_loss": "ppo"}))


def test_config_error_has_one_home():
    import lwh.config

    assert lwh.config.ConfigError is ConfigError
    assert issubclass(ConfigError, ValueError)


# -- populations ----------------------------------------------------------------------------------


def test_population_key_is_the_config_without_member_keys():
    assert MEMBER_KEYS == ("seed", "sigma_h", "beta", "train.resume_from")
    flat = {"seed": 1, "sigma_h": 0.2, "beta": 0.0, "train.resume_from": "/x", "sweep.name": "a"}
    flat |= {"algo": "lwh", "algo.hidden": [1, 2], "env.id": None}
    # The string lwh.train.population_key gave before.
    assert population_key(flat) == '{"algo": "lwh", "algo.hidden": [1, 2], "env.id": null}'
    assert population_key(dict(flat, seed=2, beta=1.0)) == population_key(flat)
    assert population_key(dict(flat, **{"train.num_envs": 4})) != population_key(flat)


def test_member_fields_are_run_context_fields_and_config_keys():
    from lwh.algos.registry import MEMBER_FIELDS as REGISTRY_FIELDS

    assert REGISTRY_FIELDS is MEMBER_FIELDS == ("seed", "sigma_h", "beta")
    assert set(MEMBER_FIELDS) <= {f.name for f in dataclasses.fields(RunContext)}
    assert set(MEMBER_FIELDS) <= {f.name for f in dataclasses.fields(ConfigSchema)}


# -- liveness -------------------------------------------------------------------------------------

NOW = 1_000_000.0


def test_a_held_lock_is_alive_whatever_mlflow_says(tmp_path):
    lock = RunLock(tmp_path)
    assert lock.acquire()
    try:
        for status in ("RUNNING", "KILLED", "FINISHED"):
            assert is_alive(tmp_path, status, 0.0, NOW)  # stale heartbeat: the lock tells
    finally:
        lock.release()
    # Released (the process ended, kill -9 included): the file stays, and says stopped.
    assert (tmp_path / ".lwh.lock").is_file()
    assert not is_alive(tmp_path, "RUNNING", NOW, NOW)


@pytest.mark.parametrize(
    ("status", "age_s", "alive"),
    [
        ("RUNNING", 0.0, True),
        ("RUNNING", STALE_S, True),
        ("RUNNING", STALE_S + 0.001, False),
        ("SCHEDULED", 10.0, True),
        ("KILLED", 10.0, False),
        ("FAILED", 10.0, False),
        ("FINISHED", 10.0, False),
    ],
)
def test_without_a_lock_file_the_heartbeat_tells(tmp_path, status, age_s, alive):
    assert STALE_S == 600.0
    assert is_alive(None, status, NOW - age_s, NOW) is alive
    assert is_alive(tmp_path / "elsewhere", status, NOW - age_s, NOW) is alive  # not on this machine
    assert is_alive(tmp_path, status, NOW - age_s, NOW) is alive  # here, but no lock file


def test_status_reports_what_is_alive_says(tmp_path):
    from experiments.status import RunRecord

    def record(status: str, run_dir: str = "", beat: float | None = None, start_ms: int = 0) -> RunRecord:
        tags = {"run_dir": run_dir} if run_dir else {}
        if beat is not None:
            tags["lwh.progress"] = f'{{"time": {beat}}}'
        return RunRecord("r", status, start_ms, tags)

    lock = RunLock(tmp_path)
    assert lock.acquire()
    try:
        assert record("RUNNING", str(tmp_path), beat=0.0).state(NOW) == "running"
        assert record("KILLED", str(tmp_path)).state(NOW) == "killed"  # MLflow's end comes first
    finally:
        lock.release()
    assert record("RUNNING", str(tmp_path), beat=NOW).state(NOW) == "stalled"
    assert record("RUNNING", beat=NOW - 60).state(NOW) == "running"
    assert record("RUNNING", beat=NOW - 601).state(NOW) == "stalled"
    assert record("RUNNING", start_ms=int((NOW - 60) * 1000)).state(NOW) == "running"  # no heartbeat yet
    assert record("FINISHED").state(NOW) == "done"


# -- the analysis side ----------------------------------------------------------------------------


def test_cells_ignore_the_seed_and_what_the_key_ignores():
    from analysis import cells

    assert sorted(cells.IGNORED_PARAMS) == ["engine.device", "seed", "train.resume_from"]
    assert set(cells.IGNORED_PREFIXES) == {"tracking.", "sweep.", "hydra."}
    assert cells.neutral_text() == {
        "algo.policy_loss": "a2c",
        "algo.ppo_epochs": "4",
        "algo.ppo_clip": "0.2",
        "algo.ppo_normalize_advantages": "True",
        "algo.reward_scale": "1.0",
        "algo.learner": "handwritten",
        "algo.compile": "True",
        "algo.hidden": "256-256-128-128",
        "algo.activation": "leaky_relu",
        "algo.layer_norm": "False",
        "engine.name": "numpy",
        **{k: str(v) for k, v in PBT_OFF.items()},
    }
    params = {"seed": "3", "algo.lr": "0.0001", "algo.reward_scale": "1.0", "algo.ppo_clip": "0.3"}
    params |= {"hydra.job": "x", "tracking.experiment": "e", "env.id": "None", "algo": "lwh"}
    assert cells._variant(params) == {"algo.lr": "0.0001", "algo.ppo_clip": "0.3"}
