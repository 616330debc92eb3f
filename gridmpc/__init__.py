"""The gridmpc application: command-line interface, in-process closed-loop runner and reports,
with the closed loop's pieces shared with the distributed runtime (``gridmpc.runtime``: the
processes, their launcher and the bus). The numerical core lives in plant/, area_controller/, wams/ and
bus_schemas/; nothing here is needed to use them as a library.

BLAS runs single-threaded in every gridmpc process unless the environment says otherwise: the
matrices here are small (at most a few hundred rows), each process has one core's worth of work
and a distributed run puts several processes on the cores; a second BLAS thread only contends
(building paper70's controllers took 2.5-3x as long with it on a loaded 2-core machine,
``benchmarks/setup_cost.py``). Set OPENBLAS_NUM_THREADS (or OMP_NUM_THREADS) to override; it has to
happen before numpy is first imported, which is why it is here.
"""
import os as _os

if not any(v in _os.environ for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")):
    _os.environ["OPENBLAS_NUM_THREADS"] = "1"
