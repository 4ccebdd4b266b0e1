"""skyfix back end: the factor graph (gtsam), batch smoothing, iSAM2 and an EKF (filterpy).

Imports fusion.core only. Public API:

- :func:`smooth` / :class:`BatchSmoother`: offline, batch Levenberg-Marquardt, staged robust kernels.
- :func:`filter_online` / :class:`OnlineSmoother` (iSAM2 or fixed-lag) / :class:`EkfFilter`: causal.
- :data:`ONLINE_ESTIMATORS`: the names ``filter_online`` accepts.
"""

from backend.batch import BatchSmoother, smooth
from backend.ekf import EkfFilter
from backend.graph import GraphBuilder
from backend.online import OnlineSmoother, filter_online

ONLINE_ESTIMATORS = ("isam2", "ekf")

__all__ = [
    "ONLINE_ESTIMATORS",
    "BatchSmoother",
    "EkfFilter",
    "GraphBuilder",
    "OnlineSmoother",
    "filter_online",
    "smooth",
]
