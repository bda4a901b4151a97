"""Train one run (or a sweep with -m): ``python run.py algo=lwh prior=naive``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# The paper presets (+experiment=...) are found wherever run.py is started from.
os.environ.setdefault("LWH_EXPERIMENTS", str(Path(__file__).resolve().parent / "experiments"))

# Small matrices: a multi-threaded BLAS only spins against the simulator and other runs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import hydra  # noqa: E402 - after the thread settings above
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from hydra.types import RunMode  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from lwh.config import ConfigError, register_configs  # noqa: E402

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Hydra entry point; returns the final success rate (for sweepers)."""
    from lwh.train import train

    hc = HydraConfig.get()
    try:
        result = train(
            cfg,
            run_dir=Path(hc.runtime.output_dir),
            launch_dir=Path(hydra.utils.get_original_cwd()),
            overrides=list(hc.overrides.task),
            # A sweep's job (any launcher) skips a finished run and resumes an interrupted one.
            reuse=hc.mode == RunMode.MULTIRUN,
        )
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        if hc.mode == RunMode.MULTIRUN:
            raise  # the launcher fails this job alone; the sweep's others go on
        sys.exit(2)
    return result.get("eval/success_rate")


if __name__ == "__main__":
    main()
