"""Independent references of the grasp evaluator's quantities for the tests (NumPy)."""

import numpy as np


def brute_force_gbar(g, f, last, window, search):
    """Steadiest `window` frames within frames (last - search, last]: the latest of ties.

    Returns (mean g, mean f, first frame) over that interval.
    """
    lo = max(0, last - search + 1)
    best = None
    for s in range(lo, last - window + 2):
        sd = np.std(g[s : s + window])
        if best is None or sd <= best[0]:
            best = (sd, s)
    s = best[1]
    return g[s : s + window].mean(), f[s : s + window].mean(), s
