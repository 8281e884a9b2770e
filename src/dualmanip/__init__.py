"""DualManip: dual-path semantic reasoning and geometric adaptation for dynamic manipulation.

The package is laid out by concept (see ``DESIGN.md`` in the shared folder):
``sim`` (MuJoCo worlds and cameras), ``robot`` (kinematics, IK, motion, gripper), ``runtime`` (clocks
and latency-in-the-loop scheduling), and later ``semantic``, ``geometric``, ``interaction``,
``baselines`` and ``bench``.
"""

from dualmanip.errors import DualManipError


def _choose_gl_backend() -> None:
    # MuJoCo reads MUJOCO_GL when it is first imported, so the off-screen default (egl) must be set
    # before any submodule imports mujoco. Problems are reported again, with a fix, by the renderer.
    import contextlib

    from dualmanip.sim.gl import configure_gl

    with contextlib.suppress(DualManipError):
        configure_gl()


_choose_gl_backend()

__all__ = ["DualManipError", "__version__"]
__version__ = "0.1.0"
