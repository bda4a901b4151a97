"""The paper's numbers and names (Wang et al., IEEE IoT Journal): Table I, Table II, labels.

Values are read from the paper's text (/work/shared/paper) and SPEC.md sections 4 and 6.
"""

from __future__ import annotations

from typing import NamedTuple

ALGO_NAMES = {"lwh": "LwH", "pofd": "POfD", "ddpgfd": "DDPGfD", "a3c": "A3C", "ddpg": "DDPG"}
PRIOR_NAMES = {"senavo": "SenAvo-Pri", "naive": "Naive-Pri", "none": "no prior", "momentum": "Momentum-Pri"}
#: Drawing and table order; names not listed follow alphabetically.
ALGO_ORDER = ["lwh", "pofd", "ddpgfd", "a3c", "ddpg"]
PRIOR_ORDER = ["senavo", "naive", "momentum", "none"]


class PaperValue(NamedTuple):
    value: float
    statistic: str  # "final": success rate of the final policy; "max": best during training


#: Table I, success rates, sparse reward. POfD's entries are its maximum during training
#: (the paper prints "0.76 (max)", "0.41 (max)"); the others are final policies.
TABLE_I = {
    ("lwh", "senavo"): PaperValue(0.97, "final"),
    ("lwh", "naive"): PaperValue(0.96, "final"),
    ("pofd", "senavo"): PaperValue(0.76, "max"),
    ("pofd", "naive"): PaperValue(0.41, "max"),
    ("ddpgfd", "senavo"): PaperValue(0.00, "final"),
    ("ddpgfd", "naive"): PaperValue(0.00, "final"),
    ("a3c", "none"): PaperValue(0.00, "final"),
}
#: The setting Table I was measured in (Sec. IV-B): a cell gets the paper's value only if
#: its config matches (LwH's sigma_h and beta; every algorithm's reward, env and budget).
TABLE_I_SETTING = {"reward": "sparse", "env": "paper", "budget": 14_000_000}
TABLE_I_LWH = {"sigma_h": 0.4, "beta": 5e-5}


class Hyperparameter(NamedTuple):
    name: str
    param: str  # the logged param
    value: object
    source: str


#: Table II (Appendix D) and the further LwH settings SPEC section 4 fixes. The paper calls
#: sigma_h a "variance"; SPEC section 3 reads it as a standard deviation (prior.sigma_is_variance).
TABLE_II = [
    Hyperparameter("Learning rate", "algo.lr", 1e-4, "Table II"),
    Hyperparameter("Batch size (t_max)", "algo.t_max", 20, "Table II"),
    Hyperparameter("Num. threads (J)", "train.num_envs", 16, "Table II"),
    Hyperparameter("Discount factor (γ)", "algo.gamma", 0.99, "Table II"),
    Hyperparameter("Training steps (T_max)", "train.total_steps", 14_000_000, "Table II"),
    Hyperparameter("Prior decay rate (β)", "beta", 5e-5, "Table II"),
    Hyperparameter("Prior policy variance σ_h(s)", "sigma_h", 0.4, "Table II"),
    Hyperparameter("σ_h read as a variance", "prior.sigma_is_variance", False, "SPEC §3"),
    Hyperparameter("Adam amsgrad", "algo.amsgrad", True, "SPEC §4 [released code]"),
    Hyperparameter("GAE λ (τ)", "algo.gae_lambda", 1.0, "SPEC §4 [released code]"),
    Hyperparameter("Entropy bonus", "algo.entropy_coef", 0.01, "SPEC §4"),
    Hyperparameter("Value-loss weight", "algo.value_coef", 0.5, "SPEC §4"),
    Hyperparameter("Reward scale", "algo.reward_scale", 1.0, "none named (SPEC §4)"),
    Hyperparameter("Evaluation tasks", "eval.episodes", 100, "Fig. 4 caption"),
]

#: Panel titles, as the paper's captions have them.
FIG4_TITLE = "({letter}) Trained with {prior}"
FIG6_TITLE = "({letter}) {prior}, σ_h = {sigma_h:g}"
FIG7_TITLE = "({letter}) {prior}, no prior decay"
FIG8_TITLES = {"eval/success_rate": "Success rate", "eval/return": "Expected return"}
FIG8_TITLE = "({letter}) {what}, {prior}"
FIG5_TITLE = "({letter}) Trajectory {roman} ({algo} trained with {prior})"


def algo_name(algo: str) -> str:
    return ALGO_NAMES.get(algo, algo)


def prior_name(prior: str) -> str:
    return PRIOR_NAMES.get(prior, prior)


def order_key(values: list[str], order: list[str]) -> dict[str, tuple[int, str]]:
    return {v: (order.index(v) if v in order else len(order), v) for v in values}
