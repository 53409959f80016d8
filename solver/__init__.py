"""icedrift solver: Lagrangian SPH sea-ice dynamics and column thermodynamics.

Array in, array out. This package never opens a file, reads the environment or
prints (its one load at import is the tbb library, below); it returns diagnostics and
warnings for the caller to act on.

Threading layer. numba's parallel kernels run on the ``tbb`` layer (oneTBB, the pinned
``tbb`` wheel) unless the user chose one (``NUMBA_THREADING_LAYER``, which numba reads
into ``numba.config.THREADING_LAYER``; "default" means no choice). When the tbb library
cannot be loaded or numba finds it incompatible, the layer is ``workqueue`` and
``THREADING_LAYER_FALLBACK`` says why (run.json records the layer that ran). The layer is
fixed at the first parallel launch, so this import, which precedes every solver kernel,
is the one place that sets it. Measured on the 2-core Intel build machine
(docs/bench/threading-layer.md): quiet, tbb gives 1.5x workqueue's mEVP throughput and a
30 % shorter free-drift step, because workqueue's sleeping workers wake 0.3-0.9 ms late
in every parallel loop; beside two busy processes the free-drift step is still 15-25 %
shorter and mEVP loses 30 %. tbb is thread- and fork-safe (workqueue aborts the process
when two Python threads launch kernels at once; GNU OpenMP is not fork-safe). Parallel
sums add in fixed blocks (solver.blocks), so results do not depend on the layer.

pip puts the wheel's libtbb.so.12 under ``<prefix>/lib``, which is not on the dynamic
loader's path (conda's is), so numba's tbb extension would not find it. Loading it here
by its full path first (RTLD_GLOBAL) satisfies the extension's link by soname.
"""
import ctypes
import sys

import numba

_TBB_SONAMES = {"linux": "libtbb.so.12", "darwin": "libtbb.12.dylib"}


def _load_tbb() -> str | None:
    """Load libtbb for numba's tbb layer; None when it loaded, else the reason it did not."""
    soname = _TBB_SONAMES.get(sys.platform)
    if soname is None:
        return f"no tbb library name is known for platform {sys.platform!r}"
    try:
        ctypes.CDLL(soname, mode=ctypes.RTLD_GLOBAL)  # on the loader's path (conda, system)
    except OSError:
        from importlib.metadata import PackageNotFoundError, distribution

        try:
            files = distribution("tbb").files or ()
        except PackageNotFoundError:
            return "the tbb package is not installed"
        paths = [f.locate() for f in files if f.name == soname]
        if not paths:
            return f"the tbb package has no {soname}"
        try:
            ctypes.CDLL(str(paths[0]), mode=ctypes.RTLD_GLOBAL)
        except OSError as exc:
            return f"{paths[0]} did not load: {exc}"
    try:
        from numba.np.ufunc import parallel, tbbpool  # noqa: F401  (links to libtbb)

        parallel._check_tbb_version_compatible()
    except (ImportError, OSError) as exc:
        return f"numba cannot use the tbb library: {exc}"
    return None


THREADING_LAYER_FALLBACK: str | None = None
if numba.config.THREADING_LAYER == "default":
    THREADING_LAYER_FALLBACK = _load_tbb()
    numba.config.THREADING_LAYER = "workqueue" if THREADING_LAYER_FALLBACK else "tbb"
elif numba.config.THREADING_LAYER in ("tbb", "safe", "threadsafe", "forksafe"):
    _load_tbb()  # the user's choice; numba reports it if the library is still missing
