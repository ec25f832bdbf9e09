"""One BLAS thread, unless the environment says otherwise (docs/decisions/018).

The method's dense products and solves are small (G's 60-odd centres by a few thousand points,
a 63 x 63 system), so BLAS threads cost more in waking and waiting than they give, and batch
workers sharing the cores fight over them. Measured: a whole run of ICT onto its 50 % remesh took
0.82x the CPU and 0.87x the wall time with one thread, a batch item 1.17 s of CPU against 1.55 s,
with the same bytes written. A user who sets any of the variables below keeps their choice.
"""

from __future__ import annotations

import os
import sys

VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def user_chose() -> bool:
    return any(name in os.environ for name in VARIABLES)


def one_thread_before_numpy() -> None:
    """For a fresh process (the CLI): set the variables BLAS reads when numpy loads it; child
    processes inherit them. Where numpy is loaded already (a test, a script calling the CLI's
    ``main``), it changes nothing."""
    if "numpy" in sys.modules or user_chose():
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"


def one_thread_now():
    """For a process that has loaded numpy (a batch worker forked from a server that imported
    the pipeline): limit the loaded BLAS libraries with threadpoolctl. Returns the limit (it
    holds while the object lives), or None when the user chose, or threadpoolctl is missing
    (an environment installed before it was a dependency: the default threads are slower,
    never wrong)."""
    if user_chose():
        return None
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return None
    return threadpool_limits(limits=1, user_api="blas")
