"""Named RGB-D-segmentation cameras on a MuJoCo model, and lifting their depth into world points.

:class:`CameraRig` renders :class:`~dualmanip.types.CameraFrame`\\ s through one reused off-screen
renderer (lifting a frame's depth into world points is :mod:`dualmanip.pointcloud`'s).

Conventions. ``T_world_cam`` uses the OpenCV camera frame (x right, y down, z forward); MuJoCo cameras
look along their -z with +y up, so ``R_cv = R_mj @ diag(1, -1, -1)``. Pixel (u, v) = (column, row) has
its centre at integer coordinates, so the principal point of a W x H image is ((W - 1) / 2, (H - 1) / 2).
``depth_m`` is **z-depth along the optical axis**, not distance along the pixel ray: mujoco's Renderer
inverts the OpenGL projection of the depth buffer, which yields eye-space z (checked in
tests/test_cameras.py, where a plane seen obliquely back-projects flat to < 1 mm across the image).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from dualmanip.cell import CAMERAS
from dualmanip.errors import DualManipError, InvalidInputError, UnknownNameError
from dualmanip.geometry import make_T
from dualmanip.pointcloud import backproject, fuse
from dualmanip.sim.deferred import Capture, DeferredFrame
from dualmanip.sim.depth_noise import NoiseDraws, StereoDepthNoise
from dualmanip.sim.gl import make_renderer
from dualmanip.types import CameraFrame, CameraIntrinsics, FloatArray

if TYPE_CHECKING:
    import mujoco

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
# The renderer reports the far clipping distance where nothing was hit; treat the last 0.1 % as "far".
_FAR_FRACTION = 0.999


def intrinsics_from_fovy(fovy_deg: float, width_px: int, height_px: int) -> CameraIntrinsics:
    """Pinhole intrinsics for MuJoCo's vertical field of view ``fovy_deg`` and square pixels."""
    if not 0.0 < fovy_deg < 180.0 or width_px <= 0 or height_px <= 0:
        raise InvalidInputError(f"need 0 < fovy_deg < 180 and a positive size, got {fovy_deg}, {width_px}x{height_px}")
    f = 0.5 * height_px / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return CameraIntrinsics(width_px, height_px, float(f), float(f), (width_px - 1) / 2.0, (height_px - 1) / 2.0)


def _camera_id(model: mujoco.MjModel, name: str) -> int:
    import mujoco

    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cam_id < 0:
        known = [model.camera(i).name for i in range(model.ncam)]
        raise UnknownNameError("camera", name, known)
    return int(cam_id)


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> FloatArray:
    """``T_world_cam`` (4x4, OpenCV camera frame) of camera ``name``; needs ``mj_kinematics`` on ``data``."""
    cam_id = _camera_id(model, name)
    R_world_mj = np.asarray(data.cam_xmat[cam_id], dtype=np.float64).reshape(3, 3)
    return make_T(R_world_mj @ _MJ_TO_CV, np.asarray(data.cam_xpos[cam_id], dtype=np.float64))


def segmentation_and_depth(
    renderer: mujoco.Renderer, model: mujoco.MjModel
) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
    """The renderer's segmentation of its current scene, and its metric z-depth from the same pass.

    ``mujoco.Renderer`` renders depth with the segmentation flags set (flat colours, for precision at
    distance), so the depth buffer a segmentation pass leaves behind is the one a depth pass would draw:
    reading it instead of rendering again saves a whole pass (a third of a frame's cost on software GL).
    The conversion to metres is the Renderer's own (reversed-Z perspective or orthographic). Where the
    Renderer's internals are not as expected (another mujoco version) it falls back to a depth pass.
    """
    import mujoco

    renderer.enable_segmentation_rendering()
    seg = renderer.render()
    renderer.disable_segmentation_rendering()
    context, rect = getattr(renderer, "_mjr_context", None), getattr(renderer, "_rect", None)
    if context is None or rect is None or getattr(renderer, "_gl_context", None) is None:
        renderer.enable_depth_rendering()
        depth = renderer.render()
        renderer.disable_depth_rendering()
        return seg, depth
    raw = np.empty((renderer.height, renderer.width), dtype=np.float32)
    mujoco.mjr_readPixels(None, raw, rect, context)
    z = np.flipud(raw).astype(np.float64)  # EGL/OSMesa images are bottom-up
    extent = model.stat.extent
    znear, zfar = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
    if renderer.scene.camera[0].orthographic:
        z = zfar - z * (zfar - znear)
    else:  # undo the reversed-Z perspective projection, in the Renderer's float32 coefficients
        c = np.float32(-0.5) * (-(zfar + znear) / (zfar - znear)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * zfar * znear) / (zfar - znear))
        z = d / (z + c)
    return seg, z.astype(np.float32)


class CameraRig:
    """The named cameras of one model rendered at one resolution through a single reused renderer.

    ``data`` passed to :meth:`render` must be up to date (``mj_forward`` or ``mj_kinematics`` since the
    last change of ``qpos``). Not thread-safe: the renderer holds one GL context. ``shadows=False``
    trades realism for speed (depth and segmentation are unaffected).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        width_px: int = 320,
        height_px: int = 240,
        cameras: Sequence[str] = CAMERAS,
        shadows: bool = True,
    ) -> None:
        import mujoco

        self.model = model
        self.cameras: tuple[str, ...] = tuple(cameras)
        self._ids = {name: _camera_id(model, name) for name in self.cameras}
        for name, cam_id in self._ids.items():
            if model.cam_sensorsize[cam_id].any():  # then MuJoCo ignores fovy; not modelled here
                raise InvalidInputError(f"camera {name!r} uses sensorsize/focal intrinsics; only fovy is supported")
        self.intrinsics = {
            name: intrinsics_from_fovy(float(model.cam_fovy[cam_id]), width_px, height_px)
            for name, cam_id in self._ids.items()
        }
        self._far_m = float(model.vis.map.zfar * model.stat.extent)
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # sites are markers for people, not surfaces a camera sees
        self._renderer: mujoco.Renderer | None = make_renderer(model, height_px, width_px)
        # Shadow maps are most of the RGB cost on software GL (about 22 of 30 ms per 320x240 RGB pass on
        # llvmpipe); the flag lives on the scene and survives update_scene.
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)

    def render(
        self,
        data: mujoco.MjData,
        camera: str,
        *,
        time_s: float | None = None,
        noise: StereoDepthNoise | None = None,
        rng: np.random.Generator | None = None,
        rgb: bool = True,
    ) -> CameraFrame:
        """RGB, z-depth (0 = no return) and geom-id segmentation of ``camera`` at ``data``'s state.

        ``rgb=False`` skips the colour pass (the costliest on software GL) and leaves ``frame.rgb`` None.

        ``time_s`` defaults to ``data.time``. ``noise`` (needs ``rng``) corrupts depth only; the
        segmentation stays exact because it is the oracle's, not the sensor's.
        """
        draws = self._noise_draws(camera, noise, rng)
        renderer = self._scene_at(data, camera)
        # One scene, two passes: colour, then ids with the depth buffer of that same pass.
        colour = renderer.render() if rgb else None
        depth, geom_ids = self._depth_ids(renderer, camera, noise, draws)
        return CameraFrame(
            camera=camera,
            time_s=float(data.time if time_s is None else time_s),
            rgb=colour,
            depth_m=depth,
            segmentation=geom_ids,
            intrinsics=self.intrinsics[camera],
            T_world_cam=camera_pose(self.model, data, camera),
        )

    def capture(
        self,
        state: mujoco.MjData,
        camera: str,
        *,
        time_s: float | None = None,
        noise: StereoDepthNoise | None = None,
        rng: np.random.Generator | None = None,
    ) -> DeferredFrame:
        """What :meth:`render` returns, as a :class:`~dualmanip.sim.deferred.DeferredFrame` that draws its
        passes when first read, from ``state``: a copy of the simulator's data now (``copy.copy(data)``,
        kept by the frame; one copy serves every camera of an instant). The noise's random draws are taken
        from ``rng`` now."""
        draws = self._noise_draws(camera, noise, rng)
        self._open_renderer()
        return DeferredFrame.of(
            Capture(self, camera, state, noise, draws),
            camera=camera,
            time_s=float(state.time if time_s is None else time_s),
            intrinsics=self.intrinsics[camera],
            T_world_cam=camera_pose(self.model, state, camera),
        )

    def _noise_draws(
        self, camera: str, noise: StereoDepthNoise | None, rng: np.random.Generator | None
    ) -> NoiseDraws | None:
        """Check the camera and the noise's rng; the noise's random numbers for one image of ``camera``."""
        if camera not in self._ids:
            raise UnknownNameError("camera", camera, self.cameras)
        if noise is None:
            return None
        if rng is None:
            raise InvalidInputError("depth noise needs an rng (np.random.default_rng(seed)) to be reproducible")
        intr = self.intrinsics[camera]
        return noise.draw((intr.height_px, intr.width_px), rng)

    def _scene_at(self, data: mujoco.MjData, camera: str) -> mujoco.Renderer:
        """The renderer with ``camera``'s scene at ``data`` loaded."""
        renderer = self._open_renderer()
        renderer.update_scene(data, camera=self._ids[camera], scene_option=self._option)
        return renderer

    def _depth_ids(
        self, renderer: mujoco.Renderer, camera: str, noise: StereoDepthNoise | None, draws: NoiseDraws | None
    ) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """The ids pass of the renderer's current scene: metric depth (noised with ``draws``) and geom ids."""
        seg, depth_raw = segmentation_and_depth(renderer, self.model)
        geom_ids = np.where(seg[..., 1] == self._geom_type, seg[..., 0], -1).astype(np.int32)
        hit = (seg[..., 0] >= 0) & (depth_raw < _FAR_FRACTION * self._far_m)
        depth = np.where(hit, depth_raw, 0.0).astype(np.float32)
        if noise is not None:
            depth = noise.apply(depth, self.intrinsics[camera].fx, draws=draws)
        return depth, geom_ids

    def _draw_colour(self, state: mujoco.MjData, camera: str) -> NDArray[np.uint8]:
        """A deferred frame's colour pass: ``camera`` at ``state``."""
        return self._scene_at(state, camera).render()

    def _draw_depth_ids(
        self, state: mujoco.MjData, camera: str, noise: StereoDepthNoise | None, draws: NoiseDraws | None
    ) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """A deferred frame's ids pass: ``camera`` at ``state``, noised with the draws taken at capture."""
        return self._depth_ids(self._scene_at(state, camera), camera, noise, draws)

    def render_all(
        self,
        data: mujoco.MjData,
        *,
        time_s: float | None = None,
        noise: StereoDepthNoise | None = None,
        rng: np.random.Generator | None = None,
    ) -> dict[str, CameraFrame]:
        """:meth:`render` every camera of the rig, in the rig's order."""
        return {c: self.render(data, c, time_s=time_s, noise=noise, rng=rng) for c in self.cameras}

    def _open_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            raise DualManipError("this CameraRig is closed; create a new one to render")
        return self._renderer

    def close(self) -> None:
        """Free the GL context; the rig cannot render afterwards. Safe to call twice."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> CameraRig:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


__all__ = ["CameraRig", "backproject", "camera_pose", "fuse", "intrinsics_from_fovy"]
