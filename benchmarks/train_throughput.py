"""End-to-end training throughput (env steps/s on one core), with evaluation and tracking,
against the limit of this network and simulator measured in the same invocation.

    python benchmarks/train_throughput.py [--steps 2000000] [--landed 46f27b4] [--async]
    python benchmarks/train_throughput.py --breakdown     # ms per piece of an iteration
    python benchmarks/train_throughput.py --populations 1,4,8,16 --machine 16 --sweep \
        --steps 1000000 --skip-single                     # populations, whole machine, sweep

Each row is a real ``run.py`` run (LwH + SenAvo-Pri, env=paper, J = 16, evaluation every
500,000 steps on 100 tasks, MLflow into a temporary sqlite store), one after another, the
machine otherwise idle; the figure is steps / wall time of the training loop from its
``result.json`` (start-up excluded). ``--landed REV`` adds the same run of another commit
(checked out in a temporary git worktree), for ratios measured side by side.

The limit: an env step costs ~0.96 MFLOP of matrix products (acting forward, training
forward and backward of the 22-256-256-128-128-5 network) plus one simulator step; with the
matmul rate and the simulator's cost per step (at 256 envs, where per-call overhead is
amortised) measured here, ``limit = 1 / (flop / rate + simulator seconds per step)``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZES = [22, 256, 256, 128, 128, 5]

#: (label, optimizer steps per 16 x 20 samples, overrides)
ROWS = [
    ("sequential, A3C's count (default)", "16", []),
    ("a3c, A3C's count", "16", ["algo.update=a3c"]),
    ("sequential, minibatches=4", "4", ["algo.minibatches=4"]),
    ("sequential, minibatches=1", "1", ["algo.minibatches=1"]),
]


def flop_per_env_step() -> int:
    """Acting forward + training forward + backward (no input gradient) of one sample."""
    macs = sum(a * b for a, b in itertools.pairwise(SIZES))
    return 2 * macs + 2 * macs + 2 * (2 * macs - SIZES[0] * SIZES[1])


def matmul_rate(seconds: float = 2.0) -> float:
    """float32 FLOP/s of numpy's matmul at (320, 256) @ (256, 256), one thread."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((320, 256), dtype=np.float32)
    b = rng.standard_normal((256, 256), dtype=np.float32)
    with threadpool_limits(1):
        for _ in range(50):
            a @ b
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            a @ b
            n += 1
        dt = time.perf_counter() - t0
    return n * 2 * 320 * 256 * 256 / dt


def simulator_seconds_per_step(num_envs: int = 256, seconds: float = 2.0) -> float:
    """Seconds per env step of the simulator with SenAvo-Pri choosing the actions."""
    from lwh.envs import UavNavVectorEnv, make_params
    from lwh.priors import make_prior

    params = make_params("paper")
    env = UavNavVectorEnv(num_envs, preset=params)
    prior = make_prior("senavo", params)
    obs, _ = env.reset(seed=0)
    start = np.ones(num_envs, dtype=bool)
    rng = np.random.default_rng(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        mu, std = prior(obs, start)
        obs, _, term, trunc, _ = env.step(mu + std * rng.standard_normal(mu.shape))
        start = term | trunc
        n += num_envs
    return (time.perf_counter() - t0) / n


def breakdown(seconds: float = 2.0) -> list[tuple[str, float]]:
    """Milliseconds of each piece of a synchronous iteration (J = 16, t_max = 20), in process."""
    from lwh.algos.handwritten import lwh_loss_grad, update
    from lwh.algos.lwh import LwHConfig, LwHRunner, segment_major
    from lwh.envs import make_params
    from lwh.priors import NaiveLegs
    from lwh.runs.context import RunContext

    def per_call(fn, n_min: int = 20) -> float:
        for _ in range(5):
            fn()
        n, t0 = 0, time.perf_counter()
        while n < n_min or time.perf_counter() - t0 < seconds:
            fn()
            n += 1
        return (time.perf_counter() - t0) / n * 1e3

    ctx = RunContext(make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, 0)
    with threadpool_limits(1):
        runner = LwHRunner(LwHConfig(), [ctx])
        for _ in range(20):
            runner.iterate()
        net, cfg = runner.net, runner.cfg
        rollout = runner.collector.collect(net, cfg.t_max)
        batch = segment_major(rollout, cfg)
        seg = type(batch)(*(None if x is None else np.ascontiguousarray(x[:, : cfg.t_max]) for x in batch))
        cache = net.forward_train(seg.obs)
        d_out, _ = lwh_loss_grad(cache.out, seg, cfg)
        grad = net.backward(cache, d_out, 1)[0].copy()  # (1, R)
        a3c = LwHConfig(update="a3c")
        return [
            (
                "collect one rollout (20 steps of 16 envs, acting, prior)",
                per_call(lambda: runner.collector.collect(net, 20)),
            ),
            ("acting forward, 16 observations", per_call(lambda: net.forward(rollout.obs[0]))),
            ("forward of one 20-sample segment", per_call(lambda: net.forward_train(seg.obs))),
            (
                "loss and its output gradient, one segment",
                per_call(lambda: lwh_loss_grad(cache.out, seg, cfg)),
            ),
            ("backward, one segment", per_call(lambda: net.backward(cache, d_out, 1))),
            ("Adam step over 121,733 parameters", per_call(lambda: runner.opt.step(grad.copy()))),
            ("sequential update, 16 steps", per_call(lambda: update(net, runner.opt, batch, cfg, 16))),
            ("a3c update, 16 steps", per_call(lambda: update(net, runner.opt, batch, a3c, 16))),
        ]


def adam_floor(members: int = 8, seconds: float = 2.0) -> float:
    """Seconds of the fused Adam step per member and step (A3C's count: one per 20 samples)."""
    import torch

    from lwh.algos.actor_critic import padded_size
    from lwh.algos.adam import FlatAdam

    torch.set_num_threads(1)
    width = padded_size(121_733)
    flat = np.zeros((members, width), dtype=np.float32)
    grad = np.random.default_rng(0).standard_normal((members, width), dtype=np.float32)
    opt = FlatAdam(flat, 1e-4, size=121_733)
    for _ in range(10):
        opt.step(grad)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        opt.step(grad)
        n += 1
    return (time.perf_counter() - t0) / n / members


def population_breakdown(members: int, seconds: float = 3.0) -> dict[str, float]:
    """Microseconds per env step of collection and of the update of a population, in process."""
    import dataclasses

    import torch

    from lwh.algos.lwh import LwHConfig, LwHRunner, segment_major, update
    from lwh.envs import make_params
    from lwh.priors import NaiveLegs
    from lwh.runs.context import RunContext

    ctx = RunContext(make_params("paper"), "sparse", "senavo", 0.4, False, NaiveLegs(), 5e-5, 16, 0)
    threadpool_limits(1)
    torch.set_num_threads(1)  # as the runs (train.torch_threads=1)
    runner = LwHRunner(LwHConfig(), [dataclasses.replace(ctx, seed=k) for k in range(members)])
    for _ in range(10):
        runner.iterate()
    collect = upd = 0.0
    n, t_end = 0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        rollout = runner.collector.collect(runner.net, 20)
        t1 = time.perf_counter()
        update(runner.net, runner.opt, segment_major(rollout, runner.cfg), runner.cfg, 16)
        t2 = time.perf_counter()
        collect, upd, n = collect + t1 - t0, upd + t2 - t1, n + 1
    samples = n * 16 * 20 * members
    return {"collect": collect / samples * 1e6, "update": upd / samples * 1e6}


def _wait_rss(proc: subprocess.Popen) -> tuple[int, float]:
    """Wait for a child; (exit code, its peak resident memory in MiB)."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss / 1024


def run_multirun(code_root: Path, overrides: list[str], steps: int, work: Path, name: str) -> dict:
    """One ``run.py -m`` multirun; its members' result.json, wall time and peak memory."""
    sweep = work / name
    args = [
        sys.executable, str(code_root / "run.py"), "-m", "algo=lwh", "prior=senavo",
        f"train.total_steps={steps}", f"hydra.sweep.dir={sweep}",
        f"tracking.tracking_uri=sqlite:///{work / 'mlflow.db'}", "tracking.experiment=throughput",
        "eval.trajectories=0", *overrides,
    ]  # fmt: skip
    t0 = time.perf_counter()
    with open(work / f"{name}.log", "w") as log:
        proc = subprocess.Popen(args, cwd=work, stdout=log, stderr=subprocess.STDOUT)
        code, rss = _wait_rss(proc)
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"{name} failed:\n{(work / f'{name}.log').read_text()[-3000:]}")
    results = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/result.json"))]
    return {"results": results, "wall": wall, "rss_mib": rss}


def run_once(code_root: Path, overrides: list[str], steps: int, work: Path, name: str) -> dict:
    """One run.py run; its result.json."""
    run_dir = work / name
    args = [
        sys.executable, str(code_root / "run.py"), "algo=lwh", "prior=senavo",
        f"train.total_steps={steps}", f"hydra.run.dir={run_dir}",
        f"tracking.tracking_uri=sqlite:///{work / 'mlflow.db'}", "tracking.experiment=throughput",
        "eval.trajectories=0", *overrides,
    ]  # fmt: skip
    out = subprocess.run(args, cwd=work, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{name} failed:\n{out.stderr[-3000:]}")
    return json.loads((run_dir / "result.json").read_text())


def main() -> None:
    """Print one markdown table."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2_000_000, help="env steps per run")
    parser.add_argument("--landed", default=None, help="also measure this commit (e.g. 46f27b4)")
    parser.add_argument("--landed-overrides", nargs="*", default=["algo.minibatches=16"])
    parser.add_argument("--async", dest="with_async", action="store_true", help="also the async runner")
    parser.add_argument("--breakdown", action="store_true", help="only the per-piece timings")
    parser.add_argument("--skip-single", action="store_true", help="leave out the single-run rows")
    parser.add_argument("--populations", default="", help="population sizes K to measure, e.g. 1,4,8,16")
    parser.add_argument("--machine", type=int, default=0, help="runs of the whole-machine row (0: none)")
    parser.add_argument("--sweep", action="store_true", help="the card's 4-run sweep: population vs basic")
    args = parser.parse_args()
    if args.breakdown:
        print("| piece | ms |\n|---|---:|")
        for name, ms in breakdown():
            print(f"| {name} | {ms:.3f} |")
        return

    rate = matmul_rate()
    sim = simulator_seconds_per_step()
    flop = flop_per_env_step()
    limit = 1.0 / (flop / rate + sim)
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, StopIteration), open("/proc/cpuinfo") as info:
        cpu = next(ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name"))
    print(f"{cpu}, {os.cpu_count()} cores; one run at a time, {args.steps:,} env steps each")
    print(
        f"matmul {rate / 1e9:.1f} GFLOP/s; simulator {sim * 1e6:.2f} us/step at 256 envs; "
        f"{flop / 1e6:.3f} MFLOP/step -> limit {limit:,.0f} env-steps/s"
    )
    if not args.skip_single:
        single_rows(args, limit)
    if args.populations or args.machine or args.sweep:
        population_rows(args, limit)


def population_rows(args: argparse.Namespace, limit: float) -> None:
    """Populations of K on one core, the whole machine, and the card's sweep."""
    floor = adam_floor()
    print()
    print(
        f"Adam floor: {floor * 1e6:.0f} us per member step over 121,733 parameters "
        f"(fused, K = 8) = {floor / 20 * 1e6:.2f} us per env step at A3C's count"
    )
    sizes = [int(k) for k in args.populations.split(",") if k]
    with tempfile.TemporaryDirectory(prefix="lwh-population-") as tmp:
        work = Path(tmp)
        if sizes:
            print()
            print(f"Populations on one core, {args.steps:,} env steps per member, default update:")
            print()
            print("| K | env steps/s (all members) | share of limit | eval | tracking | peak memory | "
                  "collection + update + Adam floor (in process) |")  # fmt: skip
            print("|---:|---:|---:|---:|---:|---:|---|")
            base_rss = None
            for k in sizes:
                seeds = ",".join(str(s) for s in range(k))
                one_core = [f"seed={seeds}", "hydra.launcher.processes=1", f"hydra.launcher.max_members={k}"]
                out = run_multirun(ROOT, one_core, args.steps, work, f"pop{k}")
                res = out["results"]
                wall = max(r["wall_s"] for r in res)
                fps = sum(r["steps"] for r in res) / wall
                ev = sum(r["eval_s"] for r in res) / wall
                tr = sum(r["tracking_s"] for r in res) / wall
                base_rss = out["rss_mib"] if base_rss is None else base_rss
                parts = population_breakdown(k)
                model = 1e6 / (parts["collect"] + parts["update"])
                mem = f"{out['rss_mib']:,.0f} MiB"
                if k > 1 and sizes[0] == 1:
                    mem += f" ({(out['rss_mib'] - base_rss) / (k - 1):,.0f} MiB per extra member)"
                print(
                    f"| {k} | {fps:,.0f} | {fps / limit:.0%} | {ev:.1%} | {tr:.1%} | {mem} | "
                    f"{parts['collect']:.1f} + {parts['update']:.1f} us/step (Adam {floor / 20 * 1e6:.1f} "
                    f"of it) -> {model:,.0f}/s |",
                    flush=True,
                )
        if args.machine:
            seeds = ",".join(str(s) for s in range(args.machine))
            out = run_multirun(ROOT, [f"seed={seeds}"], args.steps, work, "machine")
            res = out["results"]
            fps = sum(r["steps"] for r in res) / max(r["wall_s"] for r in res)
            print()
            print(
                f"Whole machine: {args.machine} runs, default launcher ({os.cpu_count()} processes): "
                f"{fps:,.0f} env steps/s aggregate over the training loops "
                f"({fps / limit:.0%} of one core's limit), "
                f"{sum(r['steps'] for r in res) / out['wall']:,.0f}/s over the command's wall time "
                f"({out['wall']:.0f} s)",
                flush=True,
            )
        if args.sweep:
            card = ["prior=naive", "sigma_h=0.2,0.3,0.4,0.5"]
            pop = run_multirun(ROOT, card, args.steps, work, "sweep_population")
            basic = run_multirun(ROOT, [*card, "hydra/launcher=basic"], args.steps, work, "sweep_basic")
            print()
            print(f"The card's sweep (4 runs of {args.steps:,} steps), wall time of the command:")
            print()
            print("| launcher | wall time | env steps/s |\n|---|---:|---:|")
            for label, out in (("population (default)", pop), ("basic", basic)):
                total = sum(r["steps"] for r in out["results"])
                print(f"| {label} | {out['wall']:.0f} s | {total / out['wall']:,.0f} |")
            print(f"\nratio basic / population: {basic['wall'] / pop['wall']:.2f}", flush=True)


def single_rows(args: argparse.Namespace, limit: float) -> None:
    """Single runs of each update (and of a landed commit)."""
    print()
    print("| run | optimizer steps per 16 x 20 samples | env steps/s | share of limit | eval | tracking |")
    print("|---|---:|---:|---:|---:|---:|")
    rows = list(ROWS)
    if args.with_async:
        rows.append(("async (16 processes, 2 cores)", "1 per worker segment", ["algo.runner=async"]))
    with tempfile.TemporaryDirectory(prefix="lwh-throughput-") as tmp:
        work = Path(tmp)
        plan = [(label, count, overrides, ROOT) for label, count, overrides in rows]
        if args.landed:
            tree = work / "landed"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), args.landed],
                           check=True, capture_output=True)  # fmt: skip
            label = f"landed {args.landed} ({' '.join(args.landed_overrides)})"
            plan.insert(0, (label, "16", args.landed_overrides, tree))
        try:
            for i, (label, count, overrides, code_root) in enumerate(plan):
                result = run_once(code_root, overrides, args.steps, work, f"run{i}")
                fps = result["steps"] / result["wall_s"]
                eval_share = result["eval_s"] / result["wall_s"]
                tracking_share = result["tracking_s"] / result["wall_s"]
                print(
                    f"| {label} | {count} | {fps:,.0f} | {fps / limit:.0%} "
                    f"| {eval_share:.1%} | {tracking_share:.1%} |",
                    flush=True,
                )
        finally:
            if args.landed:
                remove = ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(work / "landed")]
                subprocess.run(remove, capture_output=True)


if __name__ == "__main__":
    main()
