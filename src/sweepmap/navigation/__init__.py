"""Navigation stage: strapdown INS, error-state Kalman filter, aiding, RTS smoother (issue 4).

``navigate(session, fixes, calibration=..., config=...)`` returns a
:class:`~sweepmap.types.NavigationResult`; :mod:`sweepmap.navigation.output` writes
``trajectory.csv`` and ``nav_status.csv``. See docs/navigation.md.
"""

from sweepmap.navigation.config import SOURCES, NavigationConfig
from sweepmap.navigation.output import write_nav_status, write_trajectory
from sweepmap.navigation.run import navigate

__all__ = ["SOURCES", "NavigationConfig", "navigate", "write_nav_status", "write_trajectory"]
