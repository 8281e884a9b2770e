"""DualManip: dual-path semantic reasoning and geometric adaptation for dynamic manipulation.

The package is laid out by concept (see ``DESIGN.md`` in the shared folder):
``sim`` (MuJoCo worlds and cameras), ``robot`` (kinematics, IK, motion, gripper), ``runtime`` (clocks
and latency-in-the-loop scheduling), and later ``semantic``, ``geometric``, ``interaction``,
``baselines`` and ``bench``.
"""

from dualmanip.errors import DualManipError

__all__ = ["DualManipError", "__version__"]
__version__ = "0.1.0"
