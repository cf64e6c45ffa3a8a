"""The worker rules of ``spark_gym.processes``: a worker's share of the cores, and what limiting its threads sets."""

from __future__ import annotations

import os

import pytest
import torch

from spark_gym.processes import THREAD_VARIABLES, available_cores, limit_threads, thread_share


def test_thread_share_is_cores_over_workers_and_at_least_one():
    assert thread_share(1, cores=16) == 16
    assert thread_share(3, cores=16) == 5
    assert thread_share(16, cores=16) == thread_share(40, cores=16) == 1
    assert thread_share(1) == available_cores() >= 1


def test_limit_threads_sets_the_pools_of_libraries_loaded_before_and_after(monkeypatch):
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    threads = torch.get_num_threads()
    try:
        limit_threads(1)
        assert torch.get_num_threads() == 1  # torch was loaded already: its pool is resized
        assert all(os.environ[name] == "1" for name in THREAD_VARIABLES)  # read by libraries loaded later
    finally:
        torch.set_num_threads(threads)


def test_invalid_input():
    for bad in (0, -1, 1.5, True, None):
        with pytest.raises(ValueError, match=r"thread_share: workers=.* must be an int >= 1"):
            thread_share(bad)
        with pytest.raises(ValueError, match=r"limit_threads: threads=.* must be an int >= 1"):
            limit_threads(bad)


def test_a_spawned_worker_importing_an_unguarded_script_stops_at_once_with_the_fix(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import multiprocessing, os\n"
        "from spark_gym.processes import check_not_bootstrapping\n"
        "check_not_bootstrapping('run_bc')  # top level, no __main__ guard: the spawned child runs this too\n"
        "worker = multiprocessing.get_context('spawn').Process(target=os.getpid)\n"
        "worker.start(); worker.join(); print('exit code', worker.exitcode)\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == "exit code 1"  # the parent passed the check; its worker did not
    assert "run_bc was called while a spawned worker process imported your script's main module" in done.stderr
    assert 'under `if __name__ == "__main__":`' in done.stderr
