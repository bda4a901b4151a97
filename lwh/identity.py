"""Run identity (placeholder until the identity module lands): what train imports."""

from __future__ import annotations

import json
from typing import Any

from lwh.config import ConfigError
from lwh.sweep import KEY_EXCLUDED, KEY_EXCLUDED_PREFIXES, KEY_NEUTRAL, run_key

RESUMABLE_KEYS = ("train.resume_from", "train.total_steps", "tracking.flush_every_s")
MEMBER_KEYS = ("seed", "sigma_h", "beta", "train.resume_from")

__all__ = ["MEMBER_KEYS", "RESUMABLE_KEYS", "check_resumable", "population_key", "run_key"]


def check_resumable(saved: dict[str, Any], now: dict[str, Any], sweep: bool = False) -> None:
    saved = {**{k: v for k, v in KEY_NEUTRAL.items() if k in now}, **saved}
    diff = sorted(
        k
        for k in set(saved) | set(now)
        if k not in RESUMABLE_KEYS
        and not k.startswith("sweep.")
        and not (sweep and (k.startswith(KEY_EXCLUDED_PREFIXES) or k in KEY_EXCLUDED))
        and saved.get(k) != now.get(k)
    )
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff[:5])
        raise ConfigError(f"cannot resume: the config differs from the checkpoint's ({shown})")


def population_key(flat: dict[str, Any]) -> str:
    kept = {k: v for k, v in flat.items() if k not in MEMBER_KEYS and not k.startswith("sweep.")}
    return json.dumps(kept, sort_keys=True, default=str)
