"""Studies on every launcher: the scheduler's rules on small real graphs, then one tiny study (2 tasks x 2 conditions
x 2 seeds, a micro encoder, real envs, post-training and BC) run here, on a local 2-CPU Ray cluster and through
submitit's local executor, giving the same rows; a failing task retried, reported with its traceback and log, while
the rest finish; a rerun skipping what finished."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spark_gym.study import LaunchConfig, StudyConfig, StudyTasksFailed, run_study
from spark_gym.study.launch import LocalBackend, Task, run_graph

from .test_study import tiny as tiny_study

TASKS = ("SparkGym/Metaworld-reach-v0", "SparkGym/Metaworld-button-press-v0")


def record_call(log: str, name: str, fail_times: int = 0) -> dict:
    """A task function: appends ``name`` to the file ``log``; fails (returns a traceback) its first ``fail_times``
    calls."""
    path = Path(log)
    calls = path.read_text().split() if path.exists() else []
    path.write_text(" ".join([*calls, name]))
    if calls.count(name) < fail_times:
        return {"key": name, "error": f"Traceback (most recent call last):\nRuntimeError: {name} broke"}
    return {"key": name}


def chain(tmp_path: Path) -> list[Task]:
    root = str(tmp_path)
    return [
        Task(root, "a", "x", {}),
        Task(root, "b", "x", {}, deps=("a",)),
        Task(root, "c", "x", {}),
        Task(root, "d", "x", {}, deps=("b", "c")),
    ]


def run_chain(tmp_path: Path, fail: dict[str, int], retries: int, done: tuple[str, ...] = ()):
    tmp_path.mkdir(parents=True, exist_ok=True)
    log = tmp_path / "calls"
    report = run_graph(chain(tmp_path), LocalBackend(), record_call,
                       item=lambda t: (str(log), t.key, fail.get(t.key, 0)), finished=lambda t: t.key in done,
                       retries=retries)  # fmt: skip
    return report, log.read_text().split() if log.exists() else []


def test_tasks_run_after_their_dependencies_in_plan_order(tmp_path):
    report, calls = run_chain(tmp_path, {}, retries=0)
    assert calls == ["a", "b", "c", "d"]
    assert [n.split(":")[1] for n in report.ran] == calls and not report.failed and not report.blocked


def test_a_failed_task_is_retried_then_reported_and_blocks_only_its_dependents(tmp_path):
    report, calls = run_chain(tmp_path, {"b": 5}, retries=2)
    assert calls == ["a", "b", "b", "b", "c"]
    (failure,) = report.failed
    assert failure.key.endswith(":b") and failure.attempts == 3 and "RuntimeError: b broke" in failure.error
    assert failure.log == str(tmp_path / "logs" / "b.log")
    assert [n.split(":")[1] for n in report.blocked] == ["d"]
    report, calls = run_chain(tmp_path / "again", {"b": 1}, retries=1)  # fails once, then succeeds
    assert calls == ["a", "b", "b", "c", "d"] and not report.failed


def test_finished_tasks_are_skipped(tmp_path):
    report, calls = run_chain(tmp_path, {}, retries=0, done=("a", "c"))
    assert calls == ["b", "d"] and [n.split(":")[1] for n in report.skipped] == ["a", "c"]


def test_bad_graphs_and_launch_settings(tmp_path):
    root = str(tmp_path)
    kwargs = dict(item=lambda t: (), finished=lambda t: False, retries=0)
    with pytest.raises(ValueError, match=r"task '.*:b' depends on \['.*:z'\], which are not earlier tasks"):
        run_graph([Task(root, "b", "x", {}, deps=("z",))], LocalBackend(), record_call, **kwargs)
    with pytest.raises(ValueError, match="two tasks are named"):
        run_graph([Task(root, "a", "x", {}), Task(root, "a", "x", {})], LocalBackend(), record_call, **kwargs)
    with pytest.raises(ValueError, match=r"launcher='slurm' is unknown; use one of \('local', 'ray', 'submitit'\)"):
        LaunchConfig(launcher="slurm")
    with pytest.raises(ValueError, match=r"LaunchConfig.retries=-1 must be an int >= 0"):
        LaunchConfig(retries=-1)
    with pytest.raises(ValueError, match=r"LaunchConfig.bc_cpus=0 must be an int >= 1"):
        LaunchConfig(bc_cpus=0)
    with pytest.raises(ValueError, match=r"StudyConfig.device='tpu': use cpu, cuda"):
        StudyConfig(device="tpu").check()


def tiny(out_dir: Path, **launch) -> StudyConfig:
    """test_study's tiny study, on 2 tasks x 2 conditions x 2 seeds."""
    return replace(
        tiny_study(out_dir),
        tasks=TASKS,
        conditions=("baseline", "spark"),
        seeds=(1, 2),
        demos=2,
        eval_every=2,
        threads=1,  # the same float arithmetic on every launcher (a task's thread count can change its last bits)
        launch=LaunchConfig(cpus=2, demo_cpus=1, post_cpus=1, **launch),
    )


def rows(record: dict) -> tuple[list, list]:
    """The runs and probe rows, with the study's own folder out of the post-trained encoders' paths."""
    out = record["meta"]["config"]["out_dir"]
    return record["runs"], [{**p, "encoder": p["encoder"].replace(out, "<out>")} for p in record["probe"]]


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return out, run_study(tiny(out))


@pytest.mark.sim
@pytest.mark.slow
def test_the_local_study_has_every_row(local_study):
    out, record = local_study
    assert [(r["condition"], r["env_id"], r["seed"]) for r in record["runs"]] == [
        (c, t, s) for c in ("baseline", "spark") for t in TASKS for s in (1, 2)
    ]
    # 2 demos, the video, 1 post-training, 8 BC and 4 probe tasks, each with its result on disk.
    assert len(record["probe"]) == 4 and record["meta"]["tasks"] == {"ran": 16, "reused": 0, "launcher": "local"}
    assert len(list((out / "tasks").rglob("*.json"))) == 16


@pytest.mark.sim
@pytest.mark.slow
def test_ray_gives_the_local_rows_and_a_rerun_skips_everything(local_study, tmp_path):
    pytest.importorskip("ray")
    _, local = local_study
    on_ray = run_study(tiny(tmp_path, launcher="ray"))
    assert rows(on_ray) == rows(local)
    assert on_ray["meta"]["tasks"]["launcher"] == "ray"
    hosts = {json.loads(p.read_text())["host"] for p in (tmp_path / "tasks").rglob("*.json")}
    assert hosts  # every task recorded where it ran
    again = run_study(tiny(tmp_path))  # locally: everything Ray finished is reused
    assert again["meta"]["tasks"] == {"ran": 0, "reused": 16, "launcher": "local"} and rows(again) == rows(local)


@pytest.mark.sim
@pytest.mark.slow
def test_submitit_local_executor_gives_the_local_rows(local_study, tmp_path):
    pytest.importorskip("submitit")
    _, local = local_study
    record = run_study(tiny(tmp_path, launcher="submitit", cluster="local"))
    assert rows(record) == rows(local)
    assert list((tmp_path / "launcher").glob("*_submitted.pkl"))  # submitit really ran jobs


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["local", "ray"])
def test_a_failing_post_training_is_retried_reported_and_the_baseline_still_finishes(local_study, tmp_path,
                                                                                   launcher):  # fmt: skip
    if launcher == "ray":
        pytest.importorskip("ray")
    out, local = local_study
    shutil.copytree(out / "demos", tmp_path / "demos")  # (the demos are not what fails; this saves their rendering)
    broken = tmp_path / "broken-video"
    broken.mkdir()
    (broken / "clip.npz").write_bytes(b"not a frame array")
    cfg = tiny(tmp_path, launcher=launcher, retries=1)
    cfg = replace(cfg, post=replace(cfg.post, data=(str(broken),)))
    unusable = r"post/spark after 2 attempts: ValueError: the only clip is unusable: .*BadZipFile"
    with pytest.raises(StudyTasksFailed, match=unusable) as failed:
        run_study(cfg)
    assert "6 tasks needing them were skipped" in str(failed.value)  # the spark condition's 4 BC runs and 2 probes
    record = json.loads((tmp_path / "results.json").read_text())
    assert rows(record)[0] == [r for r in local["runs"] if r["condition"] == "baseline"]
    (failure,) = record["failures"]
    assert failure["task"] == "post/spark" and failure["attempts"] == 2 and "BadZipFile" in failure["error"]
    log = Path(failure["log"]).read_text()
    assert log.count("task post/spark failed") == 2 and "Traceback" in log
    assert sorted(record["blocked"]) == sorted(
        [f"bc/spark/{t.split('/')[1]}/seed-{s}" for t in TASKS for s in (1, 2)]
        + [f"probe/spark/{t.split('/')[1]}" for t in TASKS]
    )
    # The intervals of what finished: the baseline's alone (the spark condition has no run to compare).
    assert set(record["intervals"]["Meta-World"]["best"]) == {"baseline"}
    assert np.isfinite([r["best"] for r in record["runs"]]).all()
