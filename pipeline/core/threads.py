"""One BLAS thread for the small dense algebra of the hot loops.

With a few dozen unknowns, BLAS threads only contend (and the refinement's workers are
already one per core). ``threadpoolctl.threadpool_limits`` looks the libraries up again on
every call, about 5 ms, which the refinement paid dozens of times per frame; a controller
made once, after the libraries are loaded, sets the limit in microseconds.
"""

from __future__ import annotations

_CONTROLLER = []


def one_blas_thread():
    """A context manager holding every loaded BLAS to one thread."""
    if not _CONTROLLER:
        # deferred: the controller lists the BLAS libraries loaded when it is made: at first use
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api="blas")
