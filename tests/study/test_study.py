"""A tiny study end to end on a real task, real demos, real post-training and real BC evaluation; a rerun reuses
what the first left; the probe CLI on the same demos; bad study configurations."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from spark_gym.study import PostTraining, StudyConfig, run_study

pytestmark = [pytest.mark.sim, pytest.mark.slow]
TASK = "SparkGym/Metaworld-reach-v0"


def tiny(out_dir) -> StudyConfig:
    return StudyConfig(
        tasks=(TASK,),
        encoder="vit-micro-random",
        conditions=("baseline", "spark", "mae"),
        preset="cortexbench-metaworld",
        seeds=(1,),
        demos=3,
        epochs=2,
        eval_every=1,
        eval_episodes=2,
        horizon=8,
        post=PostTraining(
            steps=2, batch_size=8, warmup_steps=1, decoder_width=32, decoder_depth=1, decoder_heads=2, video="demos"
        ),
        num_envs=2,
        workers=1,
        out_dir=str(out_dir),
        progress=False,
    )


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    return out, run_study(tiny(out))


def test_a_tiny_study_writes_results_tables_and_plot(study):
    out, record = study
    assert {p.name for p in out.iterdir()} >= {"results.json", "tables.md", "bars.png", "demos", "clips", "encoders"}
    assert json.loads((out / "results.json").read_text())["runs"] == record["runs"]
    assert [(r["condition"], r["seed"]) for r in record["runs"]] == [("baseline", 1), ("spark", 1), ("mae", 1)]
    for run in record["runs"]:
        assert 0.0 <= run["final"] <= run["best"] <= 1.0 and [c["epoch"] for c in run["curve"]] == [1, 2]
    assert len(list((out / "clips").glob("*.npz"))) == 3  # one clip per demo episode
    # The preset's image pipeline: demos rendered at 32 / 0.875 = 37 px, the encoder keeps the central 32.
    from spark_gym.demos.storage import DemoFile

    with DemoFile(next((out / "demos").glob("*.hdf5"))) as demos:
        assert [size for _, size in demos.views] == [37]
    bc = json.loads(next((out / "bc" / "baseline").glob("*/seed-1/results.json")).read_text())
    assert bc["protocol"]["centre_crop"] == 224 / 256
    for condition in ("spark", "mae"):
        assert (out / "encoders" / condition / "encoder" / "spark_encoder.json").exists()
    assert [p["condition"] for p in record["probe"]] == ["baseline", "spark", "mae"]
    assert all(p["test_frames"] == 501 for p in record["probe"])  # one of 3 episodes held out, 500 steps + reset
    tables = (out / "tables.md").read_text()
    assert "| gain (spark) |" in tables and "| gain (mae) |" in tables and "Representation probe" in tables
    # The post-trained encoders really differ from the baseline: different features, different probe fits.
    assert len({round(p["r2"], 9) for p in record["probe"]}) == 3


def test_a_rerun_reuses_demos_encoders_and_finished_bc_runs(study, capsys, caplog):
    out, record = study
    stamps = {p: p.stat().st_mtime_ns for p in [*out.glob("bc/*/*/*/results.json"), *out.glob("demos/*.hdf5")]}
    assert len(stamps) == 4  # 3 conditions x 1 seed, 1 demo file
    threads = torch.get_num_threads()
    try:
        with caplog.at_level(logging.INFO, logger="spark_gym.study"):
            again = run_study(replace(tiny(out), threads=1))
        assert again["meta"]["machine"]["torch_threads"] == 1 and again["meta"]["config"]["threads"] == 1
    finally:
        torch.set_num_threads(threads)
    assert again["runs"] == record["runs"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # A library function: its status lines are log records, the tables are the command lines' to print.
    assert capsys.readouterr().out == ""
    # 1 demos, 1 video, 2 post-training, 3 BC and 3 probe tasks: all finished by the first run.
    assert "tasks: 0 run, 10 finished before, 0 failed, 0 blocked, on local" in caplog.text
    assert f"wrote {out / 'results.json'}" in caplog.text
    assert again["meta"]["tasks"] == {"ran": 0, "reused": 10, "launcher": "local"}


def test_the_first_run_logged_each_task(study):
    out, _ = study
    demos = (out / "logs" / "demos" / "Metaworld-reach-v0.log").read_text()
    assert f"demos {TASK}: 3 expert demos" in demos
    assert "post-training vit-micro-random with spark" in (out / "logs" / "post" / "spark.log").read_text()
    result = json.loads((out / "tasks" / "bc" / "mae" / "Metaworld-reach-v0" / "seed-1.json").read_text())
    assert result["spec"]["encoder"] is None and result["encoder"].endswith("encoders/mae/encoder")


def test_probe_cli_on_the_study_demos(study, tmp_path):
    out, _ = study
    (demos,) = out.glob("demos/*.hdf5")
    target = tmp_path / "probe.json"
    cmd = [sys.executable, "-m", "spark_gym.cli", "probe", "--demos", str(demos), "--encoders", "vit-micro-random",
           str(out / "encoders" / "spark" / "encoder"), "--size", "32", "--out", str(target)]  # fmt: skip
    env = {**os.environ, "SPARK_GYM_CACHE": str(tmp_path / "cache")}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    results = json.loads(target.read_text())
    assert [r["encoder"] for r in results] == ["vit-micro-random", str(out / "encoders" / "spark" / "encoder")]
    assert "R^2" in done.stdout
    bad = subprocess.run([*cmd[:5], str(tmp_path / "missing.hdf5")], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "spark-gym probe:" in bad.stderr and "no such file" in bad.stderr


def test_probe_of_the_first_state_dims(study, tmp_path):
    from spark_gym.probe import probe_demos

    out, _ = study
    (demos,) = out.glob("demos/*.hdf5")
    (full,) = probe_demos(demos, ["vit-micro-random"], image_size=32, cache_dir=tmp_path)
    (first,) = probe_demos(demos, ["vit-micro-random"], image_size=32, cache_dir=tmp_path, state_dims=7)
    assert len(full.r2_per_dim) == 39 and len(first.r2_per_dim) == 7
    with pytest.raises(ValueError, match=r"state_dims=0 must be an int >= 1"):
        probe_demos(demos, ["vit-micro-random"], image_size=32, cache_dir=tmp_path, state_dims=0)


def test_bad_study_configurations(tmp_path):
    with pytest.raises(ValueError, match="not a registered id"):
        run_study(replace(tiny(tmp_path), tasks=("SparkGym/Metaworld-nope-v0",)))
    with pytest.raises(ValueError, match="conditions"):
        run_study(replace(tiny(tmp_path), conditions=("baseline", "simclr")))
    with pytest.raises(ValueError, match="repeats"):
        run_study(replace(tiny(tmp_path), conditions=("baseline", "baseline")))
    with pytest.raises(ValueError, match="tasks is empty"):
        run_study(replace(tiny(tmp_path), tasks=()))
    with pytest.raises(ValueError, match=r"threads=0: give an int >= 1"):
        run_study(replace(tiny(tmp_path), threads=0))
    with pytest.raises(ValueError, match=r"StudyConfig.vectorization='parallel' is not a vectorization mode"):
        run_study(replace(tiny(tmp_path), vectorization="parallel"))
    with pytest.raises(ValueError, match=r"PostTraining.video='kinetics' is unknown; use one of 'corpus', 'demos'"):
        PostTraining(video="kinetics")
    with pytest.raises(ValueError, match=r"corpus_tasks=0 must be >= 1"):
        PostTraining(corpus_tasks=0)


def test_post_training_video_is_a_corpus_of_other_tasks_by_default(tmp_path):
    cfg = replace(tiny(tmp_path), conditions=("baseline", "spark"), probe=False,
                  post=replace(tiny(tmp_path).post, video="corpus", corpus_tasks=2, corpus_episodes=1))  # fmt: skip
    assert PostTraining().video == "corpus"
    run_study(cfg)
    manifest = json.loads((tmp_path / "corpus" / "corpus.json").read_text())
    assert len(manifest["tasks"]) == 2 and TASK not in manifest["tasks"]
    assert all(t.startswith("SparkGym/Metaworld-") for t in manifest["tasks"])  # the study's suite only
    assert not set(manifest["tasks"]) & set(manifest["held_out"]) and len(manifest["held_out"]) == 15
    assert not (tmp_path / "clips").exists()
    from spark_gym.encoders import load_encoder

    adapted = load_encoder(tmp_path / "encoders" / "spark" / "encoder")
    assert adapted.provenance["data"] == [str(tmp_path / "corpus")]


def test_several_cameras_train_one_policy_each_and_average_per_seed(tmp_path):
    # R3M's Kitchen report, on two Meta-World views (cheaper to render): one BC run per camera, their mean per seed.
    cfg = replace(tiny(tmp_path), conditions=("baseline",), cameras=("top_cap2", "corner3"), seeds=(1, 2),
                  probe=False)  # fmt: skip
    record = run_study(cfg)
    from spark_gym.demos.storage import DemoFile

    with DemoFile(next((tmp_path / "demos").glob("*.hdf5"))) as demos:
        assert sorted(demos.views) == [("corner3", 37), ("top_cap2", 37)]
    folder = tmp_path / "bc" / "baseline" / next(p.name for p in (tmp_path / "bc" / "baseline").iterdir())
    assert [r["seed"] for r in record["runs"]] == [1, 2]
    for run in record["runs"]:
        per_camera = {c: json.loads((folder / f"seed-{run['seed']}" / c / "results.json").read_text())["seeds"][0]
                      for c in ("top_cap2", "corner3")}  # fmt: skip
        assert per_camera["corner3"]["seed"] == run["seed"]
        bests = [per_camera[c]["best"] for c in ("top_cap2", "corner3")]
        assert run["best"] == pytest.approx(sum(bests) / 2)
        assert run["cameras"] == {c: {k: per_camera[c][k] for k in ("best", "final")} for c in per_camera}
        first = [per_camera[c]["curve"][0]["success_last"] for c in ("top_cap2", "corner3")]
        assert run["curve"][0]["success_last"] == pytest.approx(sum(first) / 2) and run["curve"][0]["epoch"] == 1


def test_feature_kinds_are_a_dimension_and_cameras_can_be_fused(tmp_path):
    cfg = replace(tiny(tmp_path), conditions=("baseline",), features=("cls", "tokens:2x2"), camera_mode="fuse",
                  cameras=("top_cap2", "corner3"))  # fmt: skip
    record = run_study(cfg)
    assert sorted(r["condition"] for r in record["runs"]) == ["baseline", "baseline (tokens:2x2)"]
    assert all("cameras" not in r for r in record["runs"])  # one fused policy per seed, not a per-camera average
    assert sorted(p["condition"] for p in record["probe"]) == ["baseline", "baseline (tokens:2x2)"]
    probed = {p["extra"]["features"]: p for p in record["probe"]}
    assert set(probed) == {"cls", "tokens:2x2"}
    # The probe read the kind's own values: a 2 x 2 token grid is 4 CLS-sized vectors, and it fits another R^2.
    assert probed["tokens:2x2"]["extra"]["feature_dim"] == 4 * probed["cls"]["extra"]["feature_dim"]
    assert probed["tokens:2x2"]["r2"] != probed["cls"]["r2"]
    tokens = tmp_path / "bc" / "baseline+tokens-2x2"
    (saved,) = tokens.glob("*/seed-1/results.json")
    result = json.loads(saved.read_text())
    assert result["protocol"]["features"] == "tokens:2x2" and result["protocol"]["camera_mode"] == "fuse"
    assert result["features"]["layout"]["views"] == 3 * 2  # 3 frames x 2 cameras
    tables = (tmp_path / "tables.md").read_text()
    assert "baseline (tokens:2x2)" in tables and "R² from each row's features (CLS unless" in tables
    with pytest.raises(ValueError, match=r"StudyConfig.features: features='patches' is unknown"):
        run_study(replace(cfg, features=("patches",), out_dir=str(tmp_path / "bad")))
    with pytest.raises(ValueError, match=r"StudyConfig.features=\('cls', 'cls'\): give distinct feature kinds"):
        run_study(replace(cfg, features=("cls", "cls"), out_dir=str(tmp_path / "bad")))


def test_the_r3m_preset_averages_its_two_cameras():
    from spark_gym.bc import preset
    from spark_gym.envs.kitchen import PROTOCOL_CAMERAS

    assert preset("r3m-kitchen").cameras == PROTOCOL_CAMERAS == ("left_cap2", "right_cap2")
    assert preset("paper", "Kitchen").cameras == PROTOCOL_CAMERAS and preset("cortexbench-metaworld").cameras is None
    with pytest.raises(ValueError, match=r"cameras=\['left_cap2', 'left_cap2'\] names 'left_cap2' twice or more"):
        preset("r3m-kitchen").replace(cameras=("left_cap2", "left_cap2"))


def test_demos_are_collected_again_for_another_render_quality(tmp_path):
    from spark_gym.demos.storage import read_meta
    from spark_gym.study.steps import ensure_demos

    kwargs = dict(episodes=1, image_size=32, workers=1, progress=False)
    fast = ensure_demos(TASK, tmp_path, **kwargs)
    assert read_meta(fast).env_kwargs["render_quality"] == "fast"
    full = ensure_demos(TASK, tmp_path, render_quality="full", **kwargs)
    assert full == fast and read_meta(full).env_kwargs["render_quality"] == "full"  # the evaluation envs follow it
    with pytest.raises(ValueError, match=r"render_quality='ultra'.*use one of"):
        replace(tiny(tmp_path), render_quality="ultra").check()


def test_bad_cameras_are_refused(tmp_path):
    cases = (
        ("top_cap2", TypeError, r"cameras='top_cap2' must be a list of camera names"),
        ((), ValueError, r"cameras=\(\) is empty; name at least one camera"),
        (("a", "a"), ValueError, r"cameras=\['a', 'a'\] names 'a' twice or more"),
    )
    for bad, error, match in cases:
        with pytest.raises(error, match=rf"StudyConfig: {match}"):
            replace(tiny(tmp_path), cameras=bad).check()


def test_a_task_is_finished_only_while_its_spec_matches_and_its_dependencies_are_older(tmp_path):
    from spark_gym.study.launch import Task
    from spark_gym.study.tasks import finished

    demos = Task(str(tmp_path), "demos/x", "demos", {"episodes": 3})
    bc = Task(str(tmp_path), "bc/x", "bc", {"seed": 1}, deps=("demos/x",))
    output = tmp_path / "bc-output"
    output.mkdir()
    for task, outputs in ((demos, []), (bc, [str(output)])):
        task.result_path.parent.mkdir(parents=True, exist_ok=True)
        task.result_path.write_text(json.dumps({"spec": task.spec, "outputs": outputs}))
    os.utime(demos.result_path, ns=(1, 1))  # the demos finished long before the BC run
    assert finished(demos) and finished(bc)
    assert not finished(replace(bc, spec={"seed": 2}))  # another protocol, seed or encoder: run again
    demos.result_path.write_text(json.dumps({"spec": demos.spec}))  # the demos ran again (another render quality)
    assert not finished(bc)
    os.utime(demos.result_path, ns=(1, 1))
    output.rmdir()  # its output was deleted
    assert not finished(bc)
