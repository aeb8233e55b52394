"""Long library calls that Ctrl-C can stop: LAPACK (an SVD, a banded Cholesky) holds the
interpreter until it returns, so the call runs on a worker thread and the calling thread waits
for it in short sleeps, where a KeyboardInterrupt is raised at once. The worker cannot be
stopped (LAPACK has no cancellation): it finishes in the background and its result is dropped.
Written here because neither numpy nor scipy offers an interruptible decomposition.
"""

from __future__ import annotations

import threading

#: Seconds between the waiting thread's looks (how late Ctrl-C can be).
POLL_SECONDS = 0.02


def interruptible(function, *args, **kwargs):
    """``function(*args, **kwargs)``, with Ctrl-C raising KeyboardInterrupt within
    ``POLL_SECONDS`` (module notes); its exception, if any, is raised here.

    Parameters
    ----------
    function : callable
        The work (numpy/scipy calls that release the GIL, as LAPACK's do).
    *args, **kwargs
        Its arguments.

    Returns
    -------
    object
        What ``function`` returned.
    """
    box: dict = {}

    def work():
        try:
            box["value"] = function(*args, **kwargs)
        except BaseException as e:  # noqa: BLE001 - carried to the caller
            box["error"] = e

    thread = threading.Thread(target=work, daemon=True, name="wfrecon-work")
    thread.start()
    while thread.is_alive():
        thread.join(POLL_SECONDS)
    if "error" in box:
        raise box["error"]
    return box["value"]
