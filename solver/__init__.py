"""icedrift solver: Lagrangian SPH sea-ice dynamics and column thermodynamics.

Array in, array out. This package never opens a file, reads the environment or
prints; it returns diagnostics and warnings for the caller to act on.

Threading layer. numba's parallel kernels run on the ``workqueue`` layer unless the
user chose one (``NUMBA_THREADING_LAYER``, which numba reads into
``numba.config.THREADING_LAYER``; "default" means no choice). The layer is fixed at
the first parallel launch, so this import, which precedes every solver kernel, is the
one place that sets it. Measured on the 2-core build machine under load 4-8
(docs/bench/solver.md, "Threading layer"): with the OpenMP layer and its default
spinning barrier, a waiting thread burns its core, so the free-drift step cost
13-30 CPU ms instead of 10-15 and the mEVP solves up to 2x the CPU time, with the
wall time the most erratic of the three; OpenMP with OMP_WAIT_POLICY=PASSIVE and
workqueue cost the same CPU time, and workqueue had the shorter mEVP wall times
under load. workqueue needs no environment variable (passive OpenMP would have to be set
before libgomp loads), survives fork, and is what the ensemble workers already use.
Its limit: it aborts the process if two Python threads launch parallel kernels at
once; nothing in icedrift does (one forecast per worker process, parallel kernels on
the main thread); set NUMBA_THREADING_LAYER=omp for such a use.
"""
import numba

if numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER = "workqueue"
