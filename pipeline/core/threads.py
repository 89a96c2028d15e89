"""One BLAS thread for the small dense algebra of the hot loops, and one OpenCV thread
where the cores are already taken.

With a few dozen unknowns, BLAS threads only contend (and the refinement's workers are
already one per core). ``threadpoolctl.threadpool_limits`` looks the libraries up again on
every call, about 5 ms, which the refinement paid dozens of times per frame; a controller
made once, after the libraries are loaded, sets the limit in microseconds.
"""

from __future__ import annotations

import contextlib

_CONTROLLER = []


def one_blas_thread():
    """A context manager holding every loaded BLAS to one thread."""
    if not _CONTROLLER:
        # deferred: the controller lists the BLAS libraries loaded when it is made: at first use
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api="blas")


@contextlib.contextmanager
def one_opencv_thread():
    """OpenCV held to one thread (its own pool stopped) while inside, as many as before
    after: for work whose threads of its own fill the cores, and around a fork (a forked
    child cannot stop a pool its parent used, and one that inherits none starts none)."""
    # deferred: core is imported where OpenCV is not (the add-on's own process)
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
