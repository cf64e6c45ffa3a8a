"""PPO and SAC (Stable-Baselines3 ``"MlpPolicy"``) on SPARK features of registered pixel tasks.

Each (task, algorithm) pair trains on ``make_sb3_env`` (a frozen encoder turns every frame into CLS
features in one batched forward per step), then runs ``eval_episodes`` deterministic episodes on a
fresh, differently seeded env and reports the mean episode return and, for tasks that score it
(Meta-World), the success rate at the episode's last step (CortexBench's protocol).

The defaults are a short CPU run that shows the pipeline end to end: a random-weight encoder and a
few thousand steps, so the returns say nothing about learning quality. For real numbers use a
pretrained encoder and ~1M steps, e.g.
``python benchmarks/sb3_agents.py --encoder dinov2-s14 --image-size 224 --timesteps 1000000 --device cuda``.
Results: ``benchmarks/results/sb3_agents.json``.

Run: ``python benchmarks/sb3_agents.py`` (``--help`` for options).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

RESULTS = Path(__file__).parent / "results"
CAVEAT = (
    "random-weight encoder and few training steps: these numbers show that the pipeline runs, "
    "not how well an agent learns"
)


@dataclass
class Args:
    env_ids: list[str] = field(default_factory=lambda: ["SparkGym/Metaworld-reach-v0", "SparkGym/DMC-reacher-easy-v0"])
    """Registered tasks to train on."""
    algos: list[str] = field(default_factory=lambda: ["ppo", "sac"])
    """Algorithms: ppo and/or sac."""
    encoder: str = "vit-tiny-random"
    """Encoder spec (preset, hf:<id> or saved directory)."""
    image_size: int = 64
    """Rendered frame side, pixels (the encoder resizes to its own resolution)."""
    frame_stack: int = 1
    """Frames whose features are fused per observation."""
    fusion: str = "concat"
    """concat or flare."""
    timesteps: int = 2000
    """Training env steps per (task, algorithm)."""
    n_envs: int = 1
    """Training sub-envs."""
    vec_env: str = "dummy"
    """dummy (one process) or subproc (spawned workers)."""
    max_episode_steps: int = 0
    """Episode length for training and evaluation; 0 keeps the task's own (Meta-World 500, DMC 1000)."""
    eval_episodes: int = 2
    """Deterministic evaluation episodes after training."""
    ppo_n_steps: int = 256
    """PPO rollout length per sub-env."""
    batch_size: int = 64
    """Minibatch size (PPO) / batch size (SAC)."""
    sac_learning_starts: int = 500
    """SAC: random steps before the first update."""
    seed: int = 0
    """Training seed; evaluation envs use seed + 1000."""
    device: str = "cpu"
    """Where the encoder and the policy run."""
    threads: int = 1
    """torch threads (tiny networks on a shared CPU are fastest at 1)."""
    out: str = str(RESULTS / "sb3_agents.json")
    """JSON output path."""


def build_model(algo: str, env, args: Args):
    from stable_baselines3 import PPO, SAC

    if algo == "ppo":
        n_steps = min(args.ppo_n_steps, max(args.timesteps // args.n_envs, 1))
        batch = min(args.batch_size, n_steps * args.n_envs)
        return PPO("MlpPolicy", env, n_steps=n_steps, batch_size=batch, seed=args.seed, device=args.device)
    if algo == "sac":
        return SAC(
            "MlpPolicy",
            env,
            buffer_size=max(args.timesteps, 1000),
            learning_starts=min(args.sac_learning_starts, args.timesteps // 2),
            batch_size=args.batch_size,
            seed=args.seed,
            device=args.device,
        )
    raise ValueError(f"algos: {algo!r} is unknown; use 'ppo' or 'sac'")


def evaluate(model, env, episodes: int) -> tuple[list[float], list[float]]:
    """Deterministic episodes on a 1-env VecEnv: (returns, last-step successes where the task has them)."""
    returns: list[float] = []
    successes: list[float] = []
    obs = env.reset()
    total = 0.0
    while len(returns) < episodes:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, done, infos = env.step(action)
        total += float(reward[0])
        if done[0]:
            returns.append(total)
            total = 0.0
            if "success" in infos[0]:
                successes.append(float(infos[0]["success"]))
    return returns, successes


def run(env_id: str, algo: str, args: Args) -> dict:
    from spark_gym.sb3 import make_sb3_env

    horizon = {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps > 0 else {}
    options = dict(
        encoder=args.encoder,
        frame_stack=args.frame_stack,
        fusion=args.fusion,
        device=args.device,
        image_size=args.image_size,
        **horizon,
    )
    env = make_sb3_env(env_id, args.n_envs, vec_env=args.vec_env, seed=args.seed, **options)
    eval_env = make_sb3_env(env_id, 1, seed=args.seed + 1000, **options)
    try:
        model = build_model(algo, env, args)
        start = time.perf_counter()
        model.learn(args.timesteps)
        train_s = time.perf_counter() - start
        start = time.perf_counter()
        returns, successes = evaluate(model, eval_env, args.eval_episodes)
        eval_s = time.perf_counter() - start
        train_episodes = [float(e["r"]) for e in model.ep_info_buffer]
    finally:
        env.close()
        eval_env.close()
    return {
        "env_id": env_id,
        "algo": algo,
        "timesteps": int(model.num_timesteps),
        "obs_dim": int(env.observation_space.shape[0]),
        "train_s": train_s,
        "train_steps_per_s": model.num_timesteps / train_s,
        "train_episodes": len(train_episodes),
        "train_return_mean": statistics.fmean(train_episodes) if train_episodes else None,
        "eval_episodes": len(returns),
        "eval_return_mean": statistics.fmean(returns),
        "eval_return_std": statistics.pstdev(returns),
        "eval_success": statistics.fmean(successes) if successes else None,
        "eval_s": eval_s,
        "note": CAVEAT if "random" in args.encoder or args.timesteps < 100_000 else "",
    }


def main(args: Args) -> list[dict]:
    import stable_baselines3

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    console = Console(width=140)
    rows = []
    for env_id in args.env_ids:
        for algo in args.algos:
            rows.append(run(env_id, algo, args))
            r = rows[-1]
            console.print(
                f"{env_id} {algo}: {r['timesteps']} steps in {r['train_s']:.0f} s, "
                f"eval return {r['eval_return_mean']:.2f} ({r['eval_episodes']} episodes, {r['eval_s']:.0f} s)"
            )
    table = Table(title=f"SB3 on SPARK features ({args.encoder}, {args.image_size} px, {args.timesteps} steps)")
    for column in ("task", "algo", "steps", "steps/s", "eval return", "eval success"):
        table.add_column(column, justify="right")
    for r in rows:
        success = "-" if r["eval_success"] is None else f"{r['eval_success']:.2f}"
        table.add_row(
            r["env_id"],
            r["algo"],
            str(r["timesteps"]),
            f"{r['train_steps_per_s']:.1f}",
            f"{r['eval_return_mean']:.2f} +- {r['eval_return_std']:.2f} (n={r['eval_episodes']})",
            success,
        )
    console.print(table)
    if any(r["note"] for r in rows):
        console.print(f"[yellow]Note: {CAVEAT}.[/]")
    write_results(
        "sb3_agents",
        args,
        rows,
        args.out,
        torch=torch.__version__,
        stable_baselines3=stable_baselines3.__version__,
        threads=torch.get_num_threads(),
    )
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
