"""The parts the training loop hands its work to, one at a time: the Checkpointer (cadence, rotation, exact restore),
the MetricLogger (history, TensorBoard names, main process only), and the module layout (old import paths, the
video reader free of torch and of the trainer)."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from spark_gym.trainer import checkpoint as ckpt
from spark_gym.trainer.checkpointer import Checkpointer
from spark_gym.trainer.config import SparkConfig
from spark_gym.trainer.distributed import Dist
from spark_gym.trainer.metrics import MetricLogger

ROOT = Path(__file__).resolve().parents[2]


class Tiny(nn.Module):
    """Stands in for an objective: trainable weights plus a frozen copy, which checkpoints leave out."""

    def __init__(self) -> None:
        super().__init__()
        self.head = nn.Linear(4, 3)
        self.frozen = nn.Linear(4, 3)


def parts(seed: int = 0) -> tuple[Tiny, torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    torch.manual_seed(seed)
    model = Tiny()
    optimizer = torch.optim.AdamW(model.head.parameters(), lr=0.1)
    return model, optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1 / (step + 1))


def checkpointer(folder: Path, dist: Dist | None = None, seed: int = 0, **overrides) -> Checkpointer:
    cfg = SparkConfig(data=["x"], steps=5, save_every=2, keep_last=2, **overrides)
    model, optimizer, scheduler = parts(seed)
    return Checkpointer(folder, cfg, dist or Dist(), model=model, optimizer=optimizer, scheduler=scheduler)


def a_step(saver: Checkpointer) -> None:
    saver.optimizer.zero_grad()
    saver.model.head(torch.ones(2, 4)).square().sum().backward()
    saver.optimizer.step()
    saver.scheduler.step()


def test_the_checkpointer_saves_on_schedule_keeps_the_last_and_restores_exactly(tmp_path):
    saver = checkpointer(tmp_path)
    assert saver.resume() == (0, []) and saver.last is None
    history = []
    for done in range(1, 6):
        a_step(saver)
        history.append({"step": done})
        saver.step(done, history)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["step-00000004.pt", "step-00000005.pt"]
    assert saver.last == ckpt.checkpoint_path(tmp_path, 5)
    assert "frozen.weight" not in torch.load(saver.last, weights_only=False)["model"]
    following = torch.rand(3)  # what the run draws next

    resumed = checkpointer(tmp_path, seed=1)  # other initial weights, overwritten by the checkpoint
    assert resumed.resume() == (5, history) and resumed.last == saver.last
    assert torch.equal(resumed.model.head.weight, saver.model.head.weight)
    assert resumed.scheduler.state_dict() == saver.scheduler.state_dict()
    assert torch.equal(torch.rand(3), following)
    a_step(saver), a_step(resumed)
    assert torch.equal(resumed.model.head.weight, saver.model.head.weight)  # the optimizer state came back too

    assert checkpointer(tmp_path, resume=False).resume() == (0, [])


def test_only_the_main_process_writes_checkpoints_and_nan_weights_are_refused(tmp_path):
    other = checkpointer(tmp_path, Dist(rank=1, world=2))
    other.step(2, [])
    assert ckpt.list_checkpoints(tmp_path) == [] and other.last is None
    saver = checkpointer(tmp_path)
    saver.step(2, [])
    with torch.no_grad():
        saver.model.head.bias[0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"head.bias and 0 more\); not saved. The last good checkpoint is "):
        saver.step(4, [])
    assert ckpt.list_checkpoints(tmp_path) == [ckpt.checkpoint_path(tmp_path, 2)]


def test_resume_refuses_weights_of_another_model(tmp_path):
    checkpointer(tmp_path).save(2, [])
    wrong = checkpointer(tmp_path)
    wrong.model.extra = nn.Linear(2, 2)
    with pytest.raises(ValueError, match=r"does not match the model: missing \['extra.weight', 'extra.bias'\]"):
        wrong.resume()


def test_the_metric_logger_keeps_the_history_and_writes_the_train_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = SparkConfig(data=["x"], steps=5, log_every=2, batch_size=8, tensorboard=True, progress=True)
    with MetricLogger(tmp_path, cfg, Dist(), start=0, history=[]) as logger:
        for done in range(1, 6):
            logger.log(done, {"loss": 1.0 / done, "loss_da": 0.5}, lr=0.01, grad_norm=2.0)
    assert [h["step"] for h in logger.history] == [2, 4, 5]
    assert list(logger.history[0]) == ["step", "loss", "loss_da", "lr", "grad_norm", "pairs_per_s"]
    assert logger.history[1]["loss"] == 0.25 and all(h["pairs_per_s"] > 0 for h in logger.history)
    events = EventAccumulator(str(next((tmp_path / "tensorboard").glob("events.*"))))
    events.Reload()
    names = {"train/loss", "train/loss_da", "train/lr", "train/grad_norm", "train/pairs_per_s"}
    assert set(events.Tags()["scalars"]) == names
    assert [e.step for e in events.Scalars("train/loss")] == [2, 4, 5]

    quiet = SparkConfig(data=["x"], steps=2, log_every=1, tensorboard=True, progress=True)
    with MetricLogger(tmp_path / "rank1", quiet, Dist(rank=1, world=2), start=1, history=[{"step": 1}]) as logger:
        logger.log(2, {"loss": 1.0}, lr=0.01, grad_norm=1.0)
    assert [h["step"] for h in logger.history] == [1, 2] and not (tmp_path / "rank1").exists()


def test_old_import_paths_name_the_same_objects():
    import spark_gym.video
    from spark_gym.trainer import config, data, distributed, loader, model, objective_config, sources, ssl
    from spark_gym.trainer import video as trainer_video

    train = importlib.import_module("spark_gym.trainer.loop")

    for name in trainer_video.__all__:
        assert getattr(trainer_video, name) is getattr(spark_gym.video, name)
    assert data.VideoFolder is spark_gym.video.VideoFolder and data.ClipReadError is spark_gym.video.ClipReadError
    assert data.ArrayClips is sources.ArrayClips and data.FrameArrays is sources.FrameArrays
    assert data.ClipSource is sources.ClipSource and data.PairSampling is config.PairSampling
    assert config.SparkLossConfig is objective_config.SparkLossConfig is model.SparkLossConfig
    assert config.SSLConfig is objective_config.SSLConfig is ssl.SSLConfig
    assert train.Dist is distributed.Dist and train.init_distributed is distributed.init_distributed
    assert train.build_data is loader.build_data and train.steps_for_epochs is loader.steps_for_epochs


def test_the_configs_import_no_torch_at_module_level():
    for name in ("config.py", "objective_config.py"):
        tree = ast.parse((ROOT / "spark_gym" / "trainer" / name).read_text())
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        modules = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
        modules += [n.module or "" for n in top if isinstance(n, ast.ImportFrom)]
        assert not [m for m in modules if m.split(".")[0] == "torch"], name


def test_the_video_reader_imports_neither_torch_nor_the_trainer_nor_gymnasium():
    code = (
        "import sys, spark_gym.video\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'gymnasium', 'av')"
        " or m.startswith(('spark_gym.trainer', 'spark_gym.envs', 'spark_gym.demos'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert done.stdout.strip() == "[]"  # PyAV too is imported only on first use
