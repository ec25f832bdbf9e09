"""BLAS threads (fmc_pipeline/blas_threads.py): one for a run and for each batch worker, unless
the user's environment sets a count. Checked in fresh processes, with threadpoolctl reading the
loaded BLAS libraries' real thread counts."""

import json
import os
import subprocess
import sys

import numpy as np

from fmc_pipeline.blas_threads import VARIABLES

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


def test_a_pool_worker_uses_one_blas_thread_unless_the_user_sets_one():
    """The worker starts with numpy loaded (the forkserver imported the pipeline), so the limit
    is set through threadpoolctl (worker.init_local_worker)."""
    start = "import numpy, scipy.linalg\nfrom fmc_pipeline.batch.worker import init_local_worker\n"
    assert min(_blas_threads(start)) >= 2
    assert set(_blas_threads(start + "init_local_worker()\n")) == {1}
    assert set(_blas_threads(start + "init_local_worker()\n", OPENBLAS_NUM_THREADS="2")) == {2}
