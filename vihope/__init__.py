"""ViHOPE: visuotactile in-hand object pose estimation with shape completion (RA-L 2023).

The estimator library. It never imports ``vihope_env``: frames may come from any source.
"""

from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.symmetry import Symmetry

__all__ = ["PoseEstimate", "VisuoTactileFrame", "Symmetry"]
__version__ = "0.1.0"
