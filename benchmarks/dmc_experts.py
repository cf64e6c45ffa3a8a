"""Train the DeepMind Control experts: SB3 SAC on states, one task after another, resumable.

For each task (``<domain>-<task>``, in the order given) SAC trains on :class:`DMCStateEnv` (dm_control
without rendering; the observation is the flat state the registered env puts in ``info["state"]``).
Every ``eval_every`` steps the current actor, exported to numpy exactly as the expert runs it, plays
``eval_episodes`` episodes; the best one is kept. A task stops at ``max_steps``, or once an evaluation
reaches ``stop_score``, or, past ``steps``, once the best evaluation reaches ``target`` (per-task
defaults in ``DEFAULTS``). At the end of a task the best actor plays
``final_episodes`` fresh episodes and goes to ``<weights_dir>/dmc-<domain>-<task>.npz`` with a ``.json``
(task, state layout, steps, wall time, seed, eval curve, final mean score, versions).

Resuming: every ``checkpoint_every`` steps the SB3 model (actor, critics, optimisers, entropy
coefficient), its replay buffer (float64 states; up to ~0.16 GB at 400k walker steps) and the run's
progress (eval curve, best actor, wall time) go to ``<work_dir>/<task>/``; a killed run restarts from
there (the partial episode and the RNG streams are not restored). A task whose weights ``.npz`` and
``.json`` both exist is skipped.

Run: ``python benchmarks/dmc_experts.py`` (all five paper tasks) or ``--tasks walker-stand --steps 60000``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tyro

from spark_gym.demos.experts.dmc import WEIGHTS_DIR, DMCStateEnv, NumpyActor, weights_name

PAPER_ORDER = ("walker-stand", "reacher-easy", "finger-spin", "walker-walk", "cheetah-run")
# Per-task defaults: (steps, max_steps, stop_score, target, accept). ``steps`` from a probe (DESIGN.md, "DMC
# experts": walker-stand 0.91 after 60k steps of one update each) and published SAC-on-states curves.
# Past ``steps`` a task trains on, up to ``max_steps``, until its best evaluation reaches ``target``
# (the target + 0.03: the final mean on fresh seeds runs below the best of several
# evaluations). ``stop_score`` ends a task at any point. Either only ends it once the actor's mean over
# ``final_episodes`` fresh seeds reaches ``accept`` (the target): a walker-stand actor at 0.95 on
# five evaluation seeds fell on three of ten fresh ones (0.81).
DEFAULTS = {
    "walker-stand": (100_000, 150_000, 0.95, 0.93, 0.9),
    "reacher-easy": (150_000, 250_000, 0.95, 0.93, 0.9),
    "finger-spin": (150_000, 250_000, 0.9, 0.83, 0.8),
    "walker-walk": (250_000, 400_000, 0.95, 0.93, 0.9),
    "cheetah-run": (300_000, 500_000, 0.8, 0.63, 0.6),
}
# Control steps per SAC decision (DMCStateEnv's action_repeat), as in the SAC/DrQ setups for these tasks:
# one decision covers 2 or 4 control steps, so an update buys 2-4x the simulated time and the
# hard tasks train in the updates a CPU session can run. ``steps`` etc. count decisions (SB3 timesteps).
# walker-stand and reacher-easy were trained without it before it existed.
ACTION_REPEAT = {"walker-stand": 1, "reacher-easy": 1, "finger-spin": 2, "walker-walk": 2, "cheetah-run": 4}
PER_TASK_ARGS = ("tasks", "steps", "max_steps", "stop_score", "target", "accept", "action_repeat", "work_dir")
OTHER = (300_000, 300_000, 2.0, 0.0, 0.0)  # unknown tasks: a fixed budget, never stopped early
EVAL_SEED = 1_000_000  # evaluation seeds never collide with training episode seeds
FINAL_SEED = 2_000_000


@dataclass
class Args:
    tasks: tuple[str, ...] = PAPER_ORDER
    """Tasks as ``<domain>-<task>`` (dm_control names, e.g. ``ball_in_cup-catch``), trained in this order."""
    steps: tuple[int, ...] = ()
    """Env steps per task: one number for all, or one per task (empty: ``DEFAULTS``, else 300k)."""
    max_steps: tuple[int, ...] = ()
    """Most env steps per task when its best evaluation is still below ``target`` after ``steps``
    (one for all or one per task; empty: ``DEFAULTS``; never below ``steps``)."""
    stop_score: tuple[float, ...] = ()
    """Stop a task once an evaluation mean reaches this: one for all, or one per task; > 1 never stops
    (empty: ``DEFAULTS``, else never)."""
    target: tuple[float, ...] = ()
    """Past ``steps``, stop once the best evaluation reaches this (one for all or one per task; empty:
    ``DEFAULTS``, else 0: stop at ``steps``)."""
    accept: tuple[float, ...] = ()
    """A stop (``stop_score`` or ``target``) holds only when the actor's mean over ``final_episodes``
    fresh seeds reaches this; otherwise training goes on (one for all or one per task; empty: ``DEFAULTS``)."""
    action_repeat: tuple[int, ...] = ()
    """Control steps per decision: one for all or one per task (empty: ``ACTION_REPEAT``, else 1).
    Recorded in the weights' ``.json``; the expert holds its actions as long."""
    seed: int = 0
    """Seed of SAC and of the training episodes."""
    work_dir: str = "/work/notes/dmc_runs"
    """Checkpoints and progress per task (``<work_dir>/<task>/``)."""
    weights_dir: str = str(WEIGHTS_DIR)
    """Where the finished ``.npz`` / ``.json`` go."""
    log_file: str = ""
    """Append progress lines here as well as to stdout ('' for ``<work_dir>/driver.log``)."""
    eval_every: int = 10_000
    """Env steps between evaluations."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    final_episodes: int = 10
    """Episodes of the final evaluation of the best actor (fresh seeds)."""
    checkpoint_every: int = 25_000
    """Env steps between checkpoints."""
    log_every: int = 5_000
    """Env steps between progress lines."""
    session_steps: int = 0
    """Stop this invocation after this many new env steps, checkpointed (0: no limit); the next run resumes."""
    learning_rate: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 0
    """Replay capacity (0: the task's ``max_steps``, i.e. nothing is ever dropped)."""
    learning_starts: int = 5_000
    """Random-action steps before updates begin."""
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    """Env steps between updates (a resumed run takes this invocation's value). 2 runs more env steps per
    second (97 vs 57 on one core here) but fewer updates (48 vs 57 per second), and the updates are what
    the score follows: walker-stand was at 0.49 after 70k steps at 2."""
    gradient_steps: int = 1
    net_arch: tuple[int, ...] = (256, 256)
    threads: int = 1
    """torch threads (1: the fastest per process for these small MLPs)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Extra SAC keyword arguments (e.g. ``{"ent_coef": "auto_0.1"}``)."""


class Log:
    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, message: str) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}"
        print(line, flush=True)
        with self.path.open("a") as f:
            f.write(line + "\n")


def per_task(values: tuple, tasks: tuple[str, ...], name: str, column: int | None) -> list:
    count = len(tasks)
    if not values:
        if column is None:  # the action repeat
            return [ACTION_REPEAT.get(task, 1) for task in tasks]
        return [DEFAULTS.get(task, OTHER)[column] for task in tasks]
    if len(values) == 1:
        return list(values) * count
    if len(values) != count:
        raise ValueError(f"--{name} has {len(values)} values for {count} tasks; give one, or one per task")
    return list(values)


def export_actor(model: Any) -> NumpyActor:
    """SB3 SAC actor -> :class:`NumpyActor` (``latent_pi`` Linear layers, then ``mu``)."""
    actor = model.actor
    linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)]
    if any(not isinstance(m, (torch.nn.Linear, torch.nn.ReLU)) for m in actor.latent_pi):
        raise ValueError("export_actor: only Linear + ReLU actors are supported")
    hidden = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linears]
    mu = (actor.mu.weight.detach().cpu().numpy(), actor.mu.bias.detach().cpu().numpy())
    space = model.action_space
    return NumpyActor(hidden, mu, space.low, space.high)


def evaluate(actor: NumpyActor, env: DMCStateEnv, episodes: int, seed: int) -> list[float]:
    """Normalised scores (return / 1000) of ``episodes`` deterministic episodes, seeds ``seed + i``."""
    scores = []
    for i in range(episodes):
        state, _ = env.reset(seed=seed + i)
        done, info = False, {}
        while not done:
            state, _, terminated, truncated, info = env.step(actor(state))
            done = terminated or truncated
        scores.append(float(info["score"]))
    return scores


def atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    # np.savez appends .npz to names without it; find what was written.
    written = tmp if tmp.exists() else tmp.with_name(tmp.name + ".npz")
    os.replace(written, path)


def versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in ("stable-baselines3", "dm-control", "mujoco", "torch", "numpy")} | {
        "python": platform.python_version()
    }


@dataclass
class Plan:
    steps: int
    max_steps: int
    stop_score: float
    target: float
    accept: float
    action_repeat: int = 1


def train_task(name: str, plan: Plan, args: Args, log: Log) -> bool:
    """Train (or resume) one task; True when its weights were written, False when stopped by session_steps."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    domain, _, task = name.partition("-")
    budget, max_steps = plan.steps, max(plan.steps, plan.max_steps)
    out = Path(args.weights_dir) / weights_name(domain, task)
    if out.with_suffix(".npz").exists() and out.with_suffix(".json").exists():
        log(f"{name}: weights exist at {out}.npz, skipped")
        return True
    run_dir = Path(args.work_dir) / name
    run_dir.mkdir(parents=True, exist_ok=True)
    repeat = plan.action_repeat
    env, eval_env = DMCStateEnv(domain, task, repeat), DMCStateEnv(domain, task, repeat)
    env.reset(seed=args.seed)
    progress_path, model_path, buffer_path = run_dir / "progress.json", run_dir / "model.zip", run_dir / "replay.pkl"
    if progress_path.exists() and model_path.exists():
        progress = json.loads(progress_path.read_text())
        if progress.get("action_repeat", 1) != repeat:
            raise ValueError(
                f"{name}: the run in {run_dir} was trained with action repeat {progress.get('action_repeat', 1)}, "
                f"not {repeat}; pass --action-repeat {progress.get('action_repeat', 1)} or another --work-dir"
            )
        # The update schedule follows this invocation's flags, so a resumed run can change it.
        schedule = {"train_freq": args.train_freq, "gradient_steps": args.gradient_steps}
        model = SAC.load(model_path, env=env, device="cpu", **schedule)
        if buffer_path.exists():
            model.load_replay_buffer(buffer_path)
        log(f"{name}: resumed at {model.num_timesteps} steps (buffer {model.replay_buffer.size()}), {plan}, {schedule}")
    else:
        progress = {"evals": [], "best_score": -1.0, "best_step": 0, "wall_s": 0.0, "action_repeat": repeat}
        model = SAC(
            "MlpPolicy",
            env,
            learning_rate=args.learning_rate,
            buffer_size=args.buffer_size or max_steps,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            tau=args.tau,
            gamma=args.gamma,
            train_freq=args.train_freq,
            gradient_steps=args.gradient_steps,
            policy_kwargs={"net_arch": list(args.net_arch)},
            seed=args.seed,
            device="cpu",
            verbose=0,
            **args.extra,
        )
        log(f"{name}: new run, {plan}, state dim {env.observation_space.shape[0]}, {env.state_keys}")
    progress.setdefault("checks", [])  # progress files of older runs have none
    best_path, checked_path = run_dir / "best_actor.npz", run_dir / "checked_actor.npz"
    start_steps, start_wall = model.num_timesteps, time.perf_counter()
    session_end = start_steps + args.session_steps if args.session_steps else None

    def wall() -> float:
        return progress["wall_s"] + time.perf_counter() - start_wall

    def checkpoint() -> None:
        progress["steps"], progress["wall_s_at_checkpoint"] = model.num_timesteps, wall()
        atomic_write(model_path, lambda p: model.save(p))
        atomic_write(buffer_path, lambda p: model.save_replay_buffer(p))
        atomic_write(progress_path, lambda p: p.write_text(json.dumps({**progress, "wall_s": wall()}, indent=1)))

    def check(actor: NumpyActor, step: int) -> bool:
        """Play ``final_episodes`` fresh seeds; keep the actor if it is the best checked; True if it passes."""
        scores = evaluate(actor, eval_env, args.final_episodes, FINAL_SEED)
        mean = float(np.mean(scores))
        best_checked = max((c["mean"] for c in progress["checks"]), default=-1.0)
        progress["checks"].append({"step": step, "mean": mean, "std": float(np.std(scores)), "scores": scores})
        if mean > best_checked:
            atomic_write(checked_path, actor.save)
        log(f"{name}: check of the actor of step {step}: {mean:.3f}+-{np.std(scores):.3f} (accept {plan.accept})")
        return mean >= plan.accept

    def unchecked(step: int) -> bool:
        return step not in {c["step"] for c in progress["checks"]}

    load = NumpyActor.load

    class Hook(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.stop_reason = ""
            self.last_t, self.last_n = time.perf_counter(), model.num_timesteps

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if n % args.eval_every == 0 or n in (budget, max_steps):
                actor = export_actor(self.model)
                scores = evaluate(actor, eval_env, args.eval_episodes, EVAL_SEED)
                mean = float(np.mean(scores))
                progress["evals"].append({"step": n, "mean": mean, "std": float(np.std(scores)), "wall_s": wall()})
                if mean > progress["best_score"]:
                    progress["best_score"], progress["best_step"] = mean, n
                    atomic_write(best_path, actor.save)
                best, best_step = progress["best_score"], progress["best_step"]
                if mean >= plan.stop_score and check(actor, n):
                    self.stop_reason = f"eval {mean:.3f} >= stop score {plan.stop_score}, check passed"
                elif n >= budget and best >= plan.target and unchecked(best_step) and check(load(best_path), best_step):
                    self.stop_reason = f"best eval {best:.3f} >= target {plan.target} past {budget} steps, check passed"
            if n % args.log_every == 0:
                now = time.perf_counter()
                rate = (n - self.last_n) / (now - self.last_t)
                self.last_t, self.last_n = now, n
                last = progress["evals"][-1] if progress["evals"] else None
                ev = f"eval {last['mean']:.3f}+-{last['std']:.3f} @ {last['step']}" if last else "no eval yet"
                best = f"best {progress['best_score']:.3f} @ {progress['best_step']}"
                at = f"{n}/{budget} (max {max_steps}) steps, {rate:.1f} steps/s"
                log(f"{name}: {at}, {ev}, {best}, wall {wall() / 60:.1f} min")
            if self.stop_reason:
                log(f"{name}: {self.stop_reason} at {n} steps, stopping")
                return False
            if n % args.checkpoint_every == 0:
                checkpoint()
            return session_end is None or n < session_end

    hook = Hook()
    remaining = max_steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=hook, reset_num_timesteps=model.num_timesteps == 0, log_interval=None)
    done = bool(hook.stop_reason) or model.num_timesteps >= max_steps
    checkpoint()  # also when done: a finished task can be trained further by raising its steps
    if not done:
        log(f"{name}: session stopped at {model.num_timesteps}/{budget} steps, checkpointed to {run_dir}")
        env.close(), eval_env.close()
        return False
    if not best_path.exists():  # a budget below eval_every: keep the last actor
        export_actor(model).save(best_path)
    if unchecked(progress["best_step"]):
        check(load(best_path), progress["best_step"])
    # The result is the actor with the best check (the one that passed, if one did).
    result = max(progress["checks"], key=lambda c: c["mean"])
    actor, final = NumpyActor.load(checked_path), result["scores"]
    record = {
        "task": name,
        "env_id": f"SparkGym/DMC-{domain}-{task}-v0",
        "domain": domain,
        "dmc_task": task,
        "state_keys": list(env.state_keys),
        "state_slices": {},
        "state_dim": int(env.observation_space.shape[0]),
        "action_dim": int(env.action_space.shape[0]),
        "actor": {"hidden": list(args.net_arch), "activation": "relu", "output": "tanh, then action bounds"},
        "training_steps": int(model.num_timesteps),
        "action_repeat": repeat,
        "control_steps": int(model.num_timesteps) * repeat,
        "plan": asdict(plan),
        "stop_reason": hook.stop_reason or f"max_steps {max_steps} reached",
        "result_step": result["step"],
        "best_step": progress["best_step"],
        "best_eval_score": progress["best_score"],
        "checks": progress["checks"],
        "wall_time_s": round(wall(), 1),
        "seed": args.seed,
        "eval_curve": progress["evals"],
        "eval_episodes": args.eval_episodes,
        "final_episodes": args.final_episodes,
        "final_scores": final,
        "final_mean_score": float(np.mean(final)),
        "final_std_score": float(np.std(final)),
        "sac": {k: v for k, v in asdict(args).items() if k not in PER_TASK_ARGS},
        "versions": versions(),
    }
    offset = 0
    for key in env.state_keys:
        size = int(np.prod(env.dmc.observation_spec()[key].shape))
        record["state_slices"][key] = [offset, offset + size]
        offset += size
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out.with_suffix(".npz"), lambda p: actor.save(p))
    atomic_write(out.with_suffix(".json"), lambda p: p.write_text(json.dumps(record, indent=1)))
    log(
        f"{name}: done, {model.num_timesteps} steps in {wall() / 60:.1f} min, best eval {progress['best_score']:.3f} "
        f"@ {progress['best_step']}, final {record['final_mean_score']:.3f}+-{record['final_std_score']:.3f} "
        f"-> {out}.npz"
    )
    env.close(), eval_env.close()
    return True


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    log = Log(Path(args.log_file) if args.log_file else Path(args.work_dir) / "driver.log")
    for name in args.tasks:
        domain, sep, task = name.partition("-")
        if not sep or not domain or not task:
            raise ValueError(f"--tasks {name!r}: write <domain>-<task>, e.g. walker-stand or ball_in_cup-catch")
    columns = zip(
        per_task(args.steps, args.tasks, "steps", 0),
        per_task(args.max_steps or args.steps, args.tasks, "max-steps", 1),
        per_task(args.stop_score, args.tasks, "stop-score", 2),
        per_task(args.target, args.tasks, "target", 3),
        per_task(args.accept, args.tasks, "accept", 4),
        per_task(args.action_repeat, args.tasks, "action-repeat", None),
        strict=True,
    )
    plans = [Plan(*column) for column in columns]
    log(f"driver pid {os.getpid()}: tasks {list(args.tasks)}, plans {[asdict(p) for p in plans]}")
    for name, plan in zip(args.tasks, plans, strict=True):
        if not train_task(name, plan, args, log):
            return
    log("driver: all tasks done")


if __name__ == "__main__":
    main(tyro.cli(Args))
