"""icedrift service: the command line, the HTTP API, the run scheduler and the job store."""
import os as _os

# The solver's compiled kernels own both cores; numpy's BLAS calls in a forecast are short
# vector products (the thermodynamic totals of solver.thermo.column), for which OpenBLAS's
# own thread pool costs far more than it gives: ten strided dot products over the Bohai
# storm's 54,701 particles take 12 CPU ms with its default threads against 0.56 ms with
# one (docs/bench/forecast-step.md). Set before numpy is first imported by ``icedrift``
# or a service worker (``python -m service.worker``); a value already set is kept.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
