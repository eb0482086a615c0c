"""Pairing images with their CameraInfo (ROS-free), for the component and `marker samples`.

The contract sends one `/camera/camera_info` per image with the same stamp, but in either
order. An image that comes before any CameraInfo is held (only the newest one) until the
first CameraInfo arrives; after that every image uses the newest CameraInfo, so a camera
that publishes its intrinsics once (or rarely) works too. An image whose size differs from
the CameraInfo's by the same factor in both directions uses the intrinsics scaled to it;
any other mismatch drops the image ("size_mismatch")."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .detection import Detection
from .errors import ImageError
from .images import CameraModel, camera_from_info

UInt8Array = NDArray[np.uint8]


@dataclass(frozen=True)
class Frame:
    """A decoded image ready for the pipeline."""

    stamp_ns: int
    gray: UInt8Array
    camera: CameraModel
    #: the tags detected in `gray`, when detection already ran (it needs no IMU context,
    #: so the component runs it as the frame arrives, while the frame waits for that)
    detections: tuple[Detection, ...] | None = None


class FrameAssembler:
    """Keeps the newest CameraInfo; turns decoded images into Frames."""

    def __init__(self) -> None:
        self.camera: CameraModel | None = None
        self.camera_stamp_ns: int | None = None
        self.pending: tuple[int, UInt8Array] | None = None
        self.waiting_images = 0  # images that arrived before any CameraInfo
        self._scaled: dict[tuple[int, int], CameraModel] = {}

    def on_camera_info(self, stamp_ns: int, msg: Any) -> list[Frame]:
        """A CameraInfo message; returns the held image as a Frame if there was one.
        Raises MarkerLocatorError for a bad CameraInfo (the previous one is kept)."""
        cam = camera_from_info(msg)
        if self.camera is None or not (
            cam.width == self.camera.width and cam.height == self.camera.height
            and np.array_equal(cam.k, self.camera.k) and np.array_equal(cam.d, self.camera.d)
            and cam.model == self.camera.model
        ):
            self.camera = cam
            self._scaled.clear()
        self.camera_stamp_ns = stamp_ns
        if self.pending is None:
            return []
        stamp, gray = self.pending
        self.pending = None
        return [self._frame(stamp, gray)]

    def on_image(self, stamp_ns: int, gray: UInt8Array) -> list[Frame]:
        """A decoded image; returns it as a Frame, or holds it when no CameraInfo has come
        yet (a held image is replaced by a newer one: only the newest waits)."""
        if self.camera is None:
            self.waiting_images += 1
            self.pending = (stamp_ns, gray)
            return []
        return [self._frame(stamp_ns, gray)]

    def _frame(self, stamp_ns: int, gray: UInt8Array) -> Frame:
        cam = self.camera
        assert cam is not None
        h, w = gray.shape[:2]
        if (w, h) != (cam.width, cam.height):
            key = (w, h)
            scaled = self._scaled.get(key)
            if scaled is None:
                sx, sy = w / cam.width, h / cam.height
                if abs(sx - sy) > 1e-3 * max(sx, sy):
                    raise ImageError(
                        "size_mismatch",
                        f"image is {w}x{h} but CameraInfo is for {cam.width}x{cam.height}",
                    )
                scaled = self._scaled[key] = cam.scaled_to(w, h)
            cam = scaled
        return Frame(stamp_ns, gray, cam)

