"""The Table 4 self-supervised objectives (SimCLR, MoCo v3, DINO): each loss against a hand computation from its
paper's formula on tiny tensors, the momentum encoders and DINO's centre, the augmentations, learning on a real
micro ViT, the trainer end to end (bit-identical reruns, exact resume), and bad input."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from spark_gym.encoders import load_encoder
from spark_gym.trainer import SparkConfig, SparkLossConfig, build_model, train
from spark_gym.trainer import checkpoint as ckpt
from spark_gym.trainer.ssl import (
    DINOModel,
    MoCoV3Model,
    SimCLRModel,
    SSLConfig,
    cosine_momentum,
    dino_loss,
    moco_loss,
    nt_xent,
)
from spark_gym.trainer.views import DRAWS, augment

from .test_train import config, moving_square_clips

SSL = {"simclr": SimCLRModel, "mocov3": MoCoV3Model, "dino": DINOModel}
SMALL = SSLConfig(hidden_dim=64, proj_dim=32, dino_out_dim=128)


def _unit(rows):
    x = torch.tensor(rows, dtype=torch.float64)
    return x / x.norm(dim=1, keepdim=True)


# -- losses against the papers' formulas -----------------------------------------------------------
@pytest.mark.parametrize("tau", [0.1, 0.5])
def test_nt_xent_matches_simclr_eq1_by_hand(tau):
    z1 = [[1.0, 0.0], [0.6, 0.8]]
    z2 = [[0.8, 0.6], [0.0, 1.0]]
    views = _unit(z1 + z2).tolist()  # anchors 0..3; positives (0, 2), (1, 3)
    total = 0.0
    for a in range(4):
        positive = (a + 2) % 4
        sims = {b: sum(x * y for x, y in zip(views[a], views[b], strict=True)) for b in range(4) if b != a}
        total += -math.log(math.exp(sims[positive] / tau) / sum(math.exp(s / tau) for s in sims.values()))
    # z is normalised inside, so scaled inputs give the same loss
    got = nt_xent(3 * torch.tensor(z1), torch.tensor(z2), tau)
    assert got.item() == pytest.approx(total / 4, rel=1e-5)


def test_nt_xent_temperature_changes_the_loss():
    z1, z2 = torch.randn(4, 8, generator=torch.Generator().manual_seed(0)), torch.randn(4, 8)
    assert nt_xent(z1, z2, 0.1).item() != pytest.approx(nt_xent(z1, z2, 0.5).item(), rel=1e-3)


def test_moco_contrastive_loss_is_2_tau_cross_entropy_by_hand():
    tau = 0.2
    q = _unit([[1.0, 0.2], [0.3, 1.0], [-1.0, 0.5]])
    k = _unit([[0.9, 0.1], [0.0, 1.0], [-0.7, -0.7]])
    total = 0.0
    for i in range(3):
        logits = [float(q[i] @ k[j]) / tau for j in range(3)]
        total += -(logits[i] - math.log(sum(math.exp(v) for v in logits)))
    got = moco_loss(5 * q.float(), k.float(), tau)
    assert got.item() == pytest.approx(2 * tau * total / 3, rel=1e-5)


def test_dino_loss_by_hand_with_centre_and_temperatures():
    ts, tt = 0.1, 0.04
    student = [torch.tensor([[1.0, 0.0, -1.0]]), torch.tensor([[0.0, 0.5, 0.2]]), torch.tensor([[0.3, 0.3, 0.3]])]
    teacher = [torch.tensor([[0.2, 0.1, 0.0]]), torch.tensor([[0.0, 0.3, 0.1]])]
    center = torch.tensor([[0.05, 0.1, 0.0]])

    def softmax(v, t):
        e = [math.exp(x / t) for x in v]
        return [x / sum(e) for x in e]

    total, pairs = 0.0, 0
    for a, t in enumerate(teacher):
        p = softmax([x - c for x, c in zip(t[0].tolist(), center[0].tolist(), strict=True)], tt)
        for b, s in enumerate(student):
            if a == b:
                continue
            q = softmax(s[0].tolist(), ts)
            total += -sum(pi * math.log(qi) for pi, qi in zip(p, q, strict=True))
            pairs += 1
    assert pairs == 4  # each teacher view against the two other views
    assert dino_loss(student, teacher, center, ts, tt).item() == pytest.approx(total / pairs, rel=1e-5)


def test_cosine_momentum_schedule():
    assert cosine_momentum(0.996, 0, 100) == pytest.approx(0.996)
    assert cosine_momentum(0.996, 50, 100) == pytest.approx(0.998)
    assert cosine_momentum(0.996, 100, 100) == pytest.approx(1.0)


# -- models -------------------------------------------------------------------------------------------
def _model(objective: str, ssl: SSLConfig = SMALL):
    torch.manual_seed(0)
    return SSL[objective](load_encoder("vit-micro-random"), SparkLossConfig(), ssl)


def _frames(batch: int = 6, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, 3, 32, 32, generator=gen)
    return x, (x + 0.1 * torch.rand(batch, 3, 32, 32, generator=gen)).clamp(0, 1)


def test_dino_centre_is_an_ema_of_the_teachers_batch_mean():
    model = _model("dino", SSLConfig(hidden_dim=64, proj_dim=32, dino_out_dim=128, center_momentum=0.9))
    x_t, x_tk = _frames()
    masks = model.sample_masks(6, torch.Generator().manual_seed(1))
    views = model.views(x_t, x_tk, masks[0])
    with torch.no_grad():
        teacher = model.teacher_head(model.teacher(torch.cat(views[:2])).cls)
    model(x_t, x_tk, masks=masks)
    torch.testing.assert_close(model.center, 0.1 * teacher.mean(dim=0, keepdim=True))
    model.eval()
    before = model.center.clone()
    model(x_t, x_tk, masks=masks)
    torch.testing.assert_close(model.center, before)  # evaluation leaves the centre alone


@pytest.mark.parametrize("objective", ["dino", "mocov3"])
def test_momentum_copy_follows_the_ema_formula(objective):
    model = _model(objective)
    student, copy = (model.encoder, model.teacher) if objective == "dino" else (model.encoder, model.momentum_encoder)
    x_t, x_tk = _frames()
    optimizer = torch.optim.SGD(model.trainable_parameters(), lr=0.5)
    model(x_t, x_tk).loss.backward()
    optimizer.step()
    old = [p.detach().clone() for p in copy.parameters()]
    model.after_step(10, 100)
    m = cosine_momentum(model.momentum, 10, 100)
    assert model.momentum == (0.996 if objective == "dino" else 0.99)
    moved = 0
    for before, after, s in zip(old, copy.parameters(), student.parameters(), strict=True):
        torch.testing.assert_close(after, m * before + (1 - m) * s.detach())
        moved += int(not torch.equal(before, after))
    assert moved > 0
    fixed = [p for module in model.fixed_modules() for p in module.parameters()]
    assert fixed and all(not p.requires_grad for p in fixed)
    assert not {id(p) for p in model.trainable_parameters()} & {id(p) for p in fixed}
    assert model.num_parameters()["frozen"] == sum(p.numel() for p in fixed)


def test_mocov3_loss_is_symmetric_in_the_two_views():
    model = _model("mocov3")
    x_t, x_tk = _frames()
    masks = model.sample_masks(6, torch.Generator().manual_seed(2))
    out = model(x_t, x_tk, masks=masks)
    views = torch.cat(model.views(x_t, x_tk, masks[0]))
    with torch.no_grad():
        q1, q2 = model.predictor(model.projector(model.encoder(views).cls)).chunk(2)
        k1, k2 = model.momentum_projector(model.momentum_encoder(views).cls).chunk(2)
        expected = moco_loss(q1, k2, 0.2) + moco_loss(q2, k1, 0.2)
    assert out.loss.item() == pytest.approx(expected.item(), rel=1e-5)


def test_pair_views_read_both_frames_and_frame_views_only_the_first():
    x_t, x_tk = _frames()
    draws = torch.rand(6, 2, DRAWS, generator=torch.Generator().manual_seed(0))
    for views, second in (("pair", x_tk), ("frame", x_t)):
        model = _model("simclr", SSLConfig(hidden_dim=64, proj_dim=32, views=views))
        v1, v2 = model.views(x_t, x_tk, draws)
        torch.testing.assert_close(v1, augment(x_t, draws[:, 0], scale=(0.25, 1.0)))
        torch.testing.assert_close(v2, augment(second, draws[:, 1], scale=(0.25, 1.0)))


def test_augment_full_crop_without_jitter_is_the_identity_or_its_mirror():
    images = torch.rand(2, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    # area 1, aspect 1 (u=0.5 of the log range), centred, flip on the first image only, no jitter, no gray
    draws = torch.tensor([[1.0, 0.5, 0.5, 0.5, 0.2, 0.9, 0.5, 0.5, 0.5, 0.9]] * 2)
    draws[1, 4] = 0.7
    draws[:, 0] = 1.0 - 1e-7
    out = augment(images, draws, scale=(0.2, 1.0), ratio=(0.75, 1 / 0.75))
    torch.testing.assert_close(out[0], images[0].flip(-1), atol=1e-4, rtol=0)
    torch.testing.assert_close(out[1], images[1], atol=1e-4, rtol=0)
    gray = draws.clone()
    gray[:, 9] = 0.0
    out = augment(images, gray, scale=(0.2, 1.0), ratio=(0.75, 1 / 0.75))
    luma = 0.299 * images[1, 0] + 0.587 * images[1, 1] + 0.114 * images[1, 2]
    torch.testing.assert_close(out[1], luma.expand(3, -1, -1), atol=1e-4, rtol=0)


@pytest.mark.parametrize("objective", sorted(SSL))
def test_a_few_steps_lower_the_loss_and_reach_the_encoder(objective):
    # DINO with a fixed teacher and centre (momentum 1): the student's target is then fixed, so its loss must fall.
    ssl = SSLConfig(hidden_dim=64, proj_dim=32, dino_out_dim=128, momentum=1.0, center_momentum=1.0, local_crops=1)
    model = _model(objective, ssl if objective == "dino" else SMALL)
    x_t, x_tk = _frames(batch=8)
    masks = model.sample_masks(8, torch.Generator().manual_seed(3))
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3)
    losses = []
    for step in range(25):
        optimizer.zero_grad()
        loss = model(x_t, x_tk, masks=masks).loss
        loss.backward()
        losses.append(loss.item())
        optimizer.step()
        model.after_step(step + 1, 25)
    assert any(p.grad.abs().sum() > 0 for p in model.encoder.parameters() if p.requires_grad)
    assert losses[-1] < 0.9 * losses[0], losses


def test_dino_saves_its_teacher():
    model = _model("dino")
    assert model.result_encoder() is model.teacher
    simclr = _model("simclr")
    assert simclr.result_encoder() is simclr.encoder


# -- the trainer end to end -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    return moving_square_clips(tmp_path_factory.mktemp("clips"))


def _cfg(tmp_path: Path, clips: Path, objective: str, **overrides) -> SparkConfig:
    ssl = SSLConfig(hidden_dim=64, proj_dim=32, dino_out_dim=128, local_crops=1 if objective == "dino" else 0)
    return config(tmp_path, clips, objective=objective, ssl=ssl, steps=4, save_every=2, **overrides)


@pytest.mark.parametrize("objective", sorted(SSL))
def test_pretraining_reruns_bit_identically_and_resumes_exactly(tmp_path, clips, objective):
    torch.set_num_threads(1)
    first = train(_cfg(tmp_path / "a", clips, objective))
    second = train(_cfg(tmp_path / "b", clips, objective))
    assert [h["loss"] for h in first.history] == [h["loss"] for h in second.history]
    a, b = load_encoder(first.encoder_dir), load_encoder(second.encoder_dir)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    assert a.provenance["trainer"] == objective and a.provenance["ssl"]["hidden_dim"] == 64
    # Drop the last checkpoint and the result: the rerun resumes at step 2 (momentum copy, centre, heads restored)
    run = Path(second.encoder_dir).parent
    saved = ckpt.list_checkpoints(run / "checkpoints")
    saved[-1].unlink()
    shutil.rmtree(second.encoder_dir)
    resumed = train(_cfg(tmp_path / "b", clips, objective))
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in first.history]
    c = load_encoder(resumed.encoder_dir)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), c.state_dict().values(), strict=True))


def test_bad_input(tmp_path, clips):
    with pytest.raises(ValueError, match=r"objective='byol' is unknown; use one of .*'dino', 'mocov3', 'simclr'"):
        SparkConfig(objective="byol", data=["x"]).validate()
    with pytest.raises(ValueError, match=r"views='frame' does not fit objective='spark'.*needs frame pairs"):
        SparkConfig(objective="spark", data=["x"], ssl=SSLConfig(views="frame")).validate()
    with pytest.raises(ValueError, match=r"views='clip' is unknown"):
        SSLConfig(views="clip")
    with pytest.raises(ValueError, match=r"local_crops=-1 must be an int >= 0"):
        SSLConfig(local_crops=-1)
    with pytest.raises(ValueError, match=r"temperature=0 must be > 0"):
        SSLConfig(temperature=0)
    with pytest.raises(ValueError, match=r"momentum=1.5 must lie in \[0, 1\]"):
        SSLConfig(momentum=1.5)
    with pytest.raises(ValueError, match=r"siglip encoders have no CLS token"):
        build_model(load_encoder("siglip-tiny-random"), "dino", SparkLossConfig(), SMALL)
    model = _model("simclr")
    x_t, x_tk = _frames()
    with pytest.raises(ValueError, match=r"masks must be \(draws \(6, 2, 10\),\)"):
        model(x_t, x_tk, masks=(torch.rand(6, 3, DRAWS),))
    with pytest.raises(ValueError, match=r"views='pair' needs x_tk"):
        model(x_t, None)
    with pytest.raises(ValueError, match=r"draws must be \(B, 10\)"):
        augment(x_t, torch.rand(6, 4), scale=(0.5, 1.0))
    empty = tmp_path / "empty"
    empty.mkdir()
    np.savez(empty / "clip.npz", frames=np.zeros((0, 32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match=r"(?i)frames|clips|no .*clip"):
        train(_cfg(tmp_path, empty, "simclr"))


@pytest.mark.slow
def test_torchrun_two_processes_equal_one_process_for_dino(tmp_path, clips):
    """DINO under DDP: the teacher's EMA, the all-reduced centre and the draws split by rank reproduce one process.
    (SimCLR's and MoCo v3's heads hold BatchNorm, whose batch statistics are per process, as in their papers' code
    without SyncBatchNorm, so they are close but not equal.)"""
    import json
    import subprocess
    import sys

    from .test_train import cli_args, one_thread_env

    # momentum 0.5: the saved teacher follows the student closely enough for the comparison to see it
    flags = [
        "--objective",
        "dino",
        "--hidden-dim",
        "64",
        "--proj-dim",
        "32",
        "--dino-out-dim",
        "128",
        "--momentum",
        "0.5",
    ]
    one = config(tmp_path / "one", clips, steps=3, save_every=3)
    two = config(tmp_path / "two", clips, steps=3, save_every=3)
    subprocess.run([sys.executable, "-m", "spark_gym.trainer", *cli_args(one), *flags], check=True,
                   env=one_thread_env(), capture_output=True, timeout=600)  # fmt: skip
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    out = subprocess.run([*torchrun, "-m", "spark_gym.trainer", *cli_args(two), *flags], env=one_thread_env(),
                         capture_output=True, text=True, timeout=900)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    a, b = load_encoder(Path(one.out_dir) / "encoder"), load_encoder(Path(two.out_dir) / "encoder")
    assert a.provenance["trainer"] == "dino"
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-4, msg=name)
    la = [h["loss"] for h in json.loads((Path(one.out_dir) / "history.json").read_text())]
    lb = [h["loss"] for h in json.loads((Path(two.out_dir) / "history.json").read_text())]
    np.testing.assert_allclose(la, lb, rtol=1e-5)
