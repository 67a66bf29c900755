"""The delete-a-group jackknife, once: every fitted value of a twin file (centerline points,
its length, the steering and speed parameters) gets its standard error the same way, from
the estimates made with one group of the data left out each time."""

from __future__ import annotations

import numpy as np


def jackknife_se(estimates: np.ndarray) -> np.ndarray:
    """Standard error of an estimate from its ``g`` leave-one-group-out values along axis 0:
    sqrt((g - 1) / g * sum of squared deviations from their mean)."""
    x = np.asarray(estimates, dtype=np.float64)
    g = len(x)
    return np.sqrt((g - 1) / g * ((x - x.mean(axis=0)) ** 2).sum(axis=0))
