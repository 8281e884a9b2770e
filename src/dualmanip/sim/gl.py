"""Choosing the OpenGL backend for off-screen rendering, and creating renderers honestly.

MuJoCo's Python bindings read ``MUJOCO_GL`` once, when ``import mujoco`` first runs, and bind PyOpenGL
to that platform (``PYOPENGL_PLATFORM``) for the life of the process. So the backend has to be chosen
*before* mujoco is imported, which is why this module imports mujoco only inside functions:

* :func:`configure_gl` sets ``MUJOCO_GL=egl`` if the user set nothing — or ``osmesa`` when no EGL
  library loads but OSMesa does. This is the only point where a fallback can still be taken.
* :func:`make_renderer` creates a ``mujoco.Renderer``. Once mujoco has been imported with one backend
  there is no in-process way to switch to another (PyOpenGL refuses a second platform), so a failure
  becomes a :class:`~dualmanip.errors.RenderBackendError` whose message says what to install or set.
"""

from __future__ import annotations

import ctypes
import os
import sys
from typing import TYPE_CHECKING

from dualmanip.errors import RenderBackendError

if TYPE_CHECKING:
    import mujoco

_ENV = "MUJOCO_GL"
_GL_CONTEXT_MODULE = "mujoco.rendering.classic.gl_context"

_FIXES = {
    "egl": (
        "no OpenGL for off-screen rendering (MUJOCO_GL=egl): install Mesa's EGL "
        "(apt-get install libegl1 libgl1-mesa-dri) or set MUJOCO_GL=osmesa"
    ),
    "osmesa": (
        "no OpenGL for off-screen rendering (MUJOCO_GL=osmesa): install OSMesa "
        "(apt-get install libosmesa6) or set MUJOCO_GL=egl"
    ),
}


def configure_gl() -> str:
    """Pick the off-screen backend unless the user already did; return the backend in effect.

    Call before the first ``import mujoco`` for the choice to matter; afterwards it only reports. Raises
    :class:`RenderBackendError` for ``MUJOCO_GL=osmesa`` without a loadable OSMesa, because then
    ``import mujoco`` itself would die with an unrelated-looking ``AttributeError`` inside PyOpenGL.
    """
    if _GL_CONTEXT_MODULE in sys.modules or "mujoco" in sys.modules:
        return gl_backend()
    if not os.environ.get(_ENV, "").strip():
        no_egl = not _loadable("EGL")
        os.environ[_ENV] = "osmesa" if no_egl and _loadable("OSMesa") else "egl"
    backend = gl_backend()
    if backend == "osmesa" and not _loadable("OSMesa"):
        raise RenderBackendError(_FIXES["osmesa"])
    return backend


def _loadable(name: str) -> bool:
    """Whether ``lib<name>.so[.N]`` loads, tried in PyOpenGL's own order so both agree."""
    for filename in [f"lib{name}.so", *(f"lib{name}.so.{i}" for i in range(9, -1, -1))]:
        try:
            ctypes.CDLL(filename)
        except OSError:
            continue
        return True
    return False


def gl_backend() -> str:
    """The backend mujoco uses (or will use once imported): ``egl``, ``osmesa``, ``glfw`` … lower-case.

    After import this is what mujoco actually read, which may differ from the current environment.
    """
    gl_context = sys.modules.get(_GL_CONTEXT_MODULE)
    read = getattr(gl_context, "_MUJOCO_GL", None) if gl_context is not None else None
    value = read if read is not None else os.environ.get(_ENV, "")
    return value.lower().strip() or "glfw"  # mujoco's own default when the variable is empty


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` of ``height`` x ``width`` pixels for ``model``.

    Raises mujoco's ``ValueError`` unchanged when the size exceeds the model's off-screen framebuffer
    (``<visual><global offwidth/offheight>``), and :class:`RenderBackendError` when no GL context can be
    created with the backend mujoco was imported with.
    """
    configure_gl()
    import mujoco  # deliberately late: see the module docstring

    backend = gl_backend()
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError:
        raise  # framebuffer too small: a model problem, mujoco's message already says how to fix it
    except Exception as err:  # EGL/OSMesa failures surface as RuntimeError, ImportError, OSError …
        fix = _FIXES.get(backend, f"no OpenGL for off-screen rendering (MUJOCO_GL={backend}): set MUJOCO_GL=egl")
        # The other backend cannot be tried here: PyOpenGL is already bound to `backend`.
        raise RenderBackendError(f"{fix} (cause: {type(err).__name__}: {err})") from err


__all__ = ["configure_gl", "gl_backend", "make_renderer"]
