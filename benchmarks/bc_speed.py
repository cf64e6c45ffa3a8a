"""Behaviour-cloning training speed: cached demo features (spark-gym, CortexBench) against encoding every
minibatch's frames again (R3M's BC), side by side on the same demos, encoder, policy and batch size.

Both variants run the same policy update; the R3M-style one first encodes the minibatch's frames with the frozen
encoder (inference mode, like R3M's ``with torch.no_grad(): encoder(images)``). The cached variant pays one
encoding pass over all demo frames up front (timed and reported), then trains on the stored features. The
ratio of a whole protocol's training (``--protocol-steps``, default R3M Kitchen's 20k) counts that pass.
Encoders have random weights: speed does not depend on the weights' values.

Run: ``python benchmarks/bc_speed.py`` (``--help`` for options). Results: benchmarks/results/bc_speed.json.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

from spark_gym.bc.dataset import cached_features
from spark_gym.bc.policy import BCPolicy
from spark_gym.demos.collect import collect_demos
from spark_gym.demos.storage import load_demos, read_meta
from spark_gym.encoders import load_encoder

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    env: str = "SparkGym/Metaworld-drawer-open-v0"
    """Task whose scripted demos are collected (with stored frames) for the measurement."""
    episodes: int = 2
    """Demos collected (each Meta-World episode has 500 steps)."""
    encoder: str = "vit-tiny-random"
    image_size: int = 224
    batch: int = 32
    """Minibatch (R3M's BC batch)."""
    timed_steps_encoded: int = 10
    """Steps timed in the encode-every-minibatch variant."""
    timed_steps_cached: int = 200
    """Steps timed in the cached variant."""
    protocol_steps: int = 20_000
    """Steps of the whole protocol the total-time ratio is computed for (R3M Kitchen: 20k)."""
    threads: int | None = None
    """torch threads for both variants (None: torch's default). On a shared CPU, 1 avoids the thread-pool stalls
    that make even a small MLP step take hundreds of ms."""
    out: str = str(RESULTS / "bc_speed.json")


def main(args: Args) -> dict:
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    folder = Path(tempfile.mkdtemp(prefix="bc-speed-"))
    demos = collect_demos(args.env, episodes=args.episodes, out=folder, image_size=args.image_size, pixels=True,
                          workers=1)  # fmt: skip
    meta = read_meta(demos)
    view = (meta.env_kwargs["camera"], args.image_size)
    episodes = load_demos(demos, pixels=[view])
    frames = np.concatenate([ep.pixels[view][:-1] for ep in episodes])
    actions = torch.from_numpy(np.concatenate([ep.actions for ep in episodes]))
    encoder = load_encoder(args.encoder)

    start = time.perf_counter()
    cache = cached_features(demos, episodes, encoder, env_id=meta.env_id, env_kwargs=meta.env_kwargs,
                            camera=view[0], image_size=args.image_size, cache_dir=folder / "cache")  # fmt: skip
    caching_s = time.perf_counter() - start
    features = torch.from_numpy(np.concatenate([f[:-1] for f in cache.features]))

    def make() -> tuple[BCPolicy, torch.optim.Optimizer]:
        policy = BCPolicy(encoder.embed_dim, actions.shape[1], (256, 256), "tanh")
        return policy, torch.optim.Adam(policy.parameters(), lr=1e-3)

    def update(policy, optimizer, x, index) -> None:
        loss = torch.nn.functional.mse_loss(policy(x), actions[index])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    generator = torch.Generator().manual_seed(0)
    policy, optimizer = make()

    def cached_step() -> None:
        index = torch.randint(len(features), (args.batch,), generator=generator)
        update(policy, optimizer, features[index], index)

    def encoded_step() -> None:
        index = torch.randint(len(frames), (args.batch,), generator=generator)
        with torch.inference_mode():
            x = encoder(frames[index.numpy()]).cls
        update(policy, optimizer, x.clone(), index)

    def timed(step, count: int) -> float:
        step()  # warm-up
        times = []
        for _ in range(count):
            begin = time.perf_counter()
            step()
            times.append(time.perf_counter() - begin)
        return statistics.median(times)

    # Interleave the two variants in rounds so machine load drifts hit both alike.
    cached_times, encoded_times = [], []
    for _ in range(2):
        cached_times.append(timed(cached_step, args.timed_steps_cached // 2))
        encoded_times.append(timed(encoded_step, max(1, args.timed_steps_encoded // 2)))
    cached_s, encoded_s = statistics.median(cached_times), statistics.median(encoded_times)
    total_cached = caching_s + args.protocol_steps * cached_s
    total_encoded = args.protocol_steps * encoded_s
    row = {
        "env": args.env,
        "encoder": args.encoder,
        "image_size": args.image_size,
        "batch": args.batch,
        "demo_frames": len(frames),
        "caching_s": caching_s,
        "cached_step_ms": 1e3 * cached_s,
        "encoded_step_ms": 1e3 * encoded_s,
        "step_ratio": encoded_s / cached_s,
        "protocol_steps": args.protocol_steps,
        "protocol_cached_s": total_cached,
        "protocol_encoded_s": total_encoded,
        "protocol_ratio": total_encoded / total_cached,
    }
    table = Table(title=f"BC training on {args.encoder} features ({args.image_size} px, batch {args.batch}; "
                        "random weights)")  # fmt: skip
    for column in ("variant", "ms / step", f"{args.protocol_steps} steps, s"):
        table.add_column(column, justify="right")
    table.add_row("cached features", f"{row['cached_step_ms']:.2f}", f"{total_cached:.0f} (caching {caching_s:.0f})")
    table.add_row("encode each minibatch", f"{row['encoded_step_ms']:.1f}", f"{total_encoded:.0f}")
    table.add_row("ratio", f"{row['step_ratio']:.0f}x", f"{row['protocol_ratio']:.1f}x (target >= 20x)")
    Console(width=140).print(table)
    write_results("bc_speed", args, [row], args.out, torch=torch.__version__, threads=torch.get_num_threads())
    return row


if __name__ == "__main__":
    main(tyro.cli(Args))
