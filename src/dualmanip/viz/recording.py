"""Episode recordings for people: a rerun ``.rrd`` (both cameras, the fused object cloud, template
correspondences, contacts, grasp poses and feasibility verdicts on the simulated-time timeline) and an
MP4 of both cameras. Open the recording with ``rerun outputs/….rrd`` (the viewer ships with rerun-sdk).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dualmanip.types import CameraFrame, FloatArray
from dualmanip.viz.video import VideoWriter, tile_frames


class EpisodeRecorder:
    def __init__(self, rrd_path: Path | None, video_path: Path | None, *, fps: float = 10.0, title: str = "") -> None:
        self.rec = None
        if rrd_path is not None:
            import rerun as rr

            rrd_path.parent.mkdir(parents=True, exist_ok=True)
            self.rec = rr.RecordingStream("dualmanip", recording_id=title or None)
            self.rec.save(str(rrd_path))
            self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.video = VideoWriter(video_path, fps) if video_path is not None else None
        self.rrd_path, self.video_path, self.title = rrd_path, video_path, title
        self._last_frame_t = -1.0

    def _time(self, t: float) -> None:
        if self.rec is not None:
            self.rec.set_time("sim_time", duration=t)

    def frames(self, t: float, frames: dict[str, CameraFrame], caption: str = "") -> None:
        if not frames:
            return
        ft = next(iter(frames.values())).time_s
        if ft <= self._last_frame_t:
            return
        self._last_frame_t = ft
        if self.video is not None:
            self.video.add(tile_frames(frames, f"{self.title} | t={ft:5.2f}s | {caption}"))
        if self.rec is None:
            return
        import rerun as rr

        self._time(ft)
        for name, f in frames.items():
            path = f"world/cameras/{name}"
            q = _quat_xyzw(f.T_world_cam[:3, :3])
            self.rec.log(path, rr.Transform3D(translation=f.T_world_cam[:3, 3], quaternion=q))  # type: ignore[arg-type]  # rerun: QuaternionLike omits lists
            K = f.intrinsics
            self.rec.log(f"{path}/image", rr.Pinhole(image_from_camera=K.K, resolution=[K.width_px, K.height_px]))
            # JPEG colour and millimetre depth: raw float frames made a 40 s episode's .rrd ~280 MB.
            if f.rgb is not None:
                self.rec.log(f"{path}/image/rgb", rr.Image(f.rgb).compress(jpeg_quality=85))
            depth_mm = np.clip(np.round(f.depth_m * 1000.0), 0, 65535).astype(np.uint16)
            self.rec.log(f"{path}/image/depth", rr.DepthImage(depth_mm, meter=1000.0))

    def cloud(self, t: float, name: str, points: FloatArray, color: tuple[int, int, int] = (120, 200, 255)) -> None:
        if self.rec is None or len(points) == 0:
            return
        import rerun as rr

        self._time(t)
        self.rec.log(f"world/{name}", rr.Points3D(points, colors=[color], radii=0.002))

    def correspondences(self, t: float, template_world: FloatArray, observed: FloatArray, matched: np.ndarray) -> None:
        """Lines from a subset of observed points to the template points they matched (argmax)."""
        if self.rec is None:
            return
        import rerun as rr

        self._time(t)
        idx = np.linspace(0, len(observed) - 1, min(64, len(observed))).astype(int)
        strips = np.stack([observed[idx], template_world[matched[idx]]], axis=1)
        self.rec.log("world/correspondence", rr.LineStrips3D(strips, colors=[(255, 200, 0)], radii=0.0008))
        self.rec.log("world/template", rr.Points3D(template_world, colors=[(200, 200, 200)], radii=0.0015))

    def grasp(
        self, t: float, T_world_grasp: FloatArray, contacts: FloatArray | None, feasible: bool, reason: str
    ) -> None:
        if self.rec is None:
            return
        import rerun as rr

        self._time(t)
        color = (40, 220, 60) if feasible else (230, 40, 40)
        origin = T_world_grasp[:3, 3]
        axes = T_world_grasp[:3, :3].T * 0.05
        self.rec.log(
            "world/grasp/axes",
            rr.Arrows3D(origins=[origin] * 3, vectors=axes, colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]),
        )
        if contacts is not None:
            self.rec.log("world/grasp/contacts", rr.Points3D(contacts, colors=[color], radii=0.005))
        self.rec.log("world/grasp/verdict", rr.TextLog(("feasible: " if feasible else "rejected: ") + reason))

    def event(self, t: float, text: str) -> None:
        if self.rec is None:
            return
        import rerun as rr

        self._time(t)
        self.rec.log("events", rr.TextLog(text))

    def close(self) -> list[Path]:
        out = []
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            assert self.rrd_path is not None
            out.append(self.rrd_path)
        if self.video is not None and self.video.frames:
            out.append(self.video.close())
        return out


def _quat_xyzw(R: FloatArray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return list(Rotation.from_matrix(R).as_quat())
