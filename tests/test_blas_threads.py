"""BLAS threads: one per run by default (cli._one_blas_thread), each batch worker's share of the
cores (batch/worker.py); the user's own setting always wins. Checked in fresh processes, with
threadpoolctl reading the loaded BLAS libraries' real thread counts."""

import json
import os
import subprocess
import sys

import numpy as np

from fmc_pipeline.batch.executors import blas_threads_for

VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
REPORT = ("import json, threadpoolctl\n"
          "print(json.dumps([i['num_threads'] for i in threadpoolctl.threadpool_info()"
          " if i['user_api'] == 'blas']))\n")


def _blas_threads(code: str, **env: str) -> list[int]:
    clean = {k: v for k, v in os.environ.items() if k not in VARIABLES}
    done = subprocess.run([sys.executable, "-c", code + REPORT], capture_output=True, text=True,
                          env={**clean, **env}, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_a_run_uses_one_blas_thread_unless_the_user_sets_one():
    start = "import numpy, scipy.linalg\n"  # both wheels' BLAS libraries loaded
    command = "from fmc_pipeline.cli import main\nmain(['--version'])\n" + start
    # the machine's default (the test needs two cores to tell them apart)
    assert min(_blas_threads(start)) >= 2
    assert set(_blas_threads(command)) == {1}
    assert set(_blas_threads(command, OPENBLAS_NUM_THREADS="2")) == {2}


def test_main_in_a_process_with_numpy_loaded_leaves_the_environment_alone(monkeypatch):
    from fmc_pipeline.cli import main

    for name in VARIABLES:
        monkeypatch.delenv(name, raising=False)
    assert np is not None and main(["--version"]) == 0
    assert not any(name in os.environ for name in VARIABLES)


def test_a_pool_worker_keeps_blas_to_its_share_of_the_cores():
    """Two workers on two cores each get one BLAS thread (worker.init_local_worker)."""
    assert blas_threads_for(2, cores=2) == 1 and blas_threads_for(1, cores=2) == 2
    assert blas_threads_for(3, cores=8) == 2 and blas_threads_for(16, cores=8) == 1
    start = "import numpy, scipy.linalg\nfrom fmc_pipeline.batch.worker import init_local_worker\n"
    assert min(_blas_threads(start)) >= 2
    assert set(_blas_threads(start + "init_local_worker(1)\n")) == {1}
