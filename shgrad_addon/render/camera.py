"""Blender's camera model without Blender: what a scene camera sees, as matrices.

``Camera`` holds exactly the values Blender renders with (the camera object's
world matrix, the camera data, the scene's render resolution and pixel
aspect) and turns them into OpenGL view and projection matrices that frame
the same image as a Blender render. It follows Blender's own computation
(``BKE_camera_params_compute_viewplane``, which Cycles mirrors):

- the *render* size is ``resolution * percentage // 100`` (integer, as
  ``BKE_render_resolution`` and Cycles compute it), and the sensor fit and
  aspect come from that size times the pixel aspect;
- sensor fit AUTO fits ``sensor_width`` to the larger of the two (pixel-aspect
  corrected) dimensions; HORIZONTAL fits ``sensor_width`` to the width and
  VERTICAL fits ``sensor_height`` to the height, whatever the aspect;
- the fitted dimension spans ``sensor * clip_start / lens`` at the near plane
  (perspective) or ``ortho_scale`` (orthographic);
- ``shift_x``/``shift_y`` move the view plane in units of the fitted
  dimension (the larger one under AUTO);
- the camera's scale is ignored: Blender normalises the axes of the object
  matrix before inverting it (camera scale never zooms a render).

Everything here is float64 numpy. ``render/`` never imports bpy;
``shgrad_addon.blender.camera.camera_from_scene`` copies a scene's values in.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..core.errors import InvalidInputError

TYPES = ("PERSP", "ORTHO")
SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")


def _identity() -> np.ndarray:
    return np.eye(4)


@dataclass(frozen=True)
class Camera:
    """A Blender camera with its scene's render size. Defaults are Blender's."""

    matrix_world: np.ndarray = field(default_factory=_identity)  # camera -> world, 4x4; may carry scale
    type: str = "PERSP"                 # PERSP or ORTHO (PANO is refused)
    lens: float = 50.0                  # focal length, mm (perspective)
    sensor_width: float = 36.0          # mm
    sensor_height: float = 24.0         # mm (used only by sensor_fit VERTICAL)
    sensor_fit: str = "AUTO"            # AUTO, HORIZONTAL or VERTICAL
    ortho_scale: float = 6.0            # width of the fitted dimension, scene units (orthographic)
    shift_x: float = 0.0                # in units of the fitted dimension
    shift_y: float = 0.0
    clip_start: float = 0.1
    clip_end: float = 1000.0
    resolution_x: int = 1920
    resolution_y: int = 1080
    resolution_percentage: int = 100
    pixel_aspect_x: float = 1.0
    pixel_aspect_y: float = 1.0

    def __post_init__(self):
        m = np.array(self.matrix_world, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise InvalidInputError(f"camera matrix_world must be a finite 4x4 matrix, got shape {m.shape}")
        m.setflags(write=False)
        object.__setattr__(self, "matrix_world", m)
        if self.type == "PANO" or self.type == "PANORAMIC":
            raise InvalidInputError("panoramic cameras are not supported by the preview renderer "
                                    "(use a perspective or orthographic camera)")
        if self.type not in TYPES:
            raise InvalidInputError(f"camera type must be one of {TYPES}, got {self.type!r}")
        if self.sensor_fit not in SENSOR_FITS:
            raise InvalidInputError(f"sensor_fit must be one of {SENSOR_FITS}, got {self.sensor_fit!r}")
        w, h = self.pixel_size()
        if w < 1 or h < 1:
            raise InvalidInputError(f"render size {w}x{h} px is empty (resolution {self.resolution_x}x"
                                    f"{self.resolution_y} at {self.resolution_percentage} %)")
        if not (self.pixel_aspect_x > 0 and self.pixel_aspect_y > 0):
            raise InvalidInputError("pixel aspect must be positive")
        if self.type == "PERSP":
            if not (self.lens > 0 and self.sensor_width > 0 and self.sensor_height > 0):
                raise InvalidInputError("a perspective camera needs a positive lens and sensor size")
            if not (0 < self.clip_start < self.clip_end):
                raise InvalidInputError(f"a perspective camera needs 0 < clip_start < clip_end, "
                                        f"got {self.clip_start}, {self.clip_end}")
        else:
            if not self.ortho_scale > 0:
                raise InvalidInputError("an orthographic camera needs a positive ortho_scale")
            if not self.clip_start < self.clip_end:
                raise InvalidInputError(f"clip_start must be below clip_end, got {self.clip_start}, {self.clip_end}")

    # -- constructors -------------------------------------------------------
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 0.0, 1.0), **settings) -> "Camera":
        """A camera at ``eye`` looking at ``target`` (Blender cameras look down their local -Z,
        local +Y up), ``up`` giving the image's upward direction; other fields by keyword."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        back = eye - target
        if not np.linalg.norm(back) > 0:
            raise InvalidInputError("look_at: eye and target coincide")
        z = back / np.linalg.norm(back)
        x = np.cross(up, z)
        if not np.linalg.norm(x) > 1e-12 * np.linalg.norm(up):
            raise InvalidInputError("look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
        return cls(matrix_world=m, **settings)

    def with_(self, **changes) -> "Camera":
        """A copy with some fields changed (dataclasses.replace, validated again)."""
        return replace(self, **changes)

    # -- image size and framing ----------------------------------------------
    def pixel_size(self) -> tuple[int, int]:
        """The rendered image's (width, height) in pixels: resolution scaled by the percentage,
        rounded down as Blender does."""
        p = int(self.resolution_percentage)
        return int(self.resolution_x) * p // 100, int(self.resolution_y) * p // 100

    def fit(self) -> str:
        """The sensor fit actually used: HORIZONTAL or VERTICAL (AUTO resolved by the aspect)."""
        if self.sensor_fit != "AUTO":
            return self.sensor_fit
        w, h = self.pixel_size()
        return "HORIZONTAL" if w * self.pixel_aspect_x >= h * self.pixel_aspect_y else "VERTICAL"

    def viewplane(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) of the image in camera space: at distance clip_start for a
        perspective camera, in scene units for an orthographic one."""
        w, h = self.pixel_size()
        ycor = self.pixel_aspect_y / self.pixel_aspect_x       # height of a pixel in units of its width
        if self.type == "ORTHO":
            size = self.ortho_scale
        else:
            size = (self.sensor_height if self.sensor_fit == "VERTICAL" else self.sensor_width) \
                * self.clip_start / self.lens
        # the number of pixel widths the fitted dimension spans
        fac = float(w) if self.fit() == "HORIZONTAL" else ycor * h
        pix = size / fac                                        # camera-space width of one pixel
        dx, dy = self.shift_x * fac, self.shift_y * fac         # shift, in pixel widths
        return ((-0.5 * w + dx) * pix, (0.5 * w + dx) * pix,
                (-0.5 * ycor * h + dy) * pix, (0.5 * ycor * h + dy) * pix)

    # -- matrices -------------------------------------------------------------
    def camera_to_world(self) -> np.ndarray:
        """matrix_world with its axes normalised: the rigid transform Blender renders from."""
        m = self.matrix_world.copy()
        lengths = np.linalg.norm(m[:3, :3], axis=0)
        if not np.all(lengths > 0):
            raise InvalidInputError("camera matrix_world has a zero-length axis")
        m[:3, :3] /= lengths
        return m

    def view_matrix(self) -> np.ndarray:
        """World -> camera space (camera looks down -Z, +Y up)."""
        return np.linalg.inv(self.camera_to_world())

    def projection_matrix(self) -> np.ndarray:
        """Camera space -> OpenGL clip space (NDC x, y, z in [-1, 1]; near plane at z = -1)."""
        l, r, b, t = self.viewplane()
        n, f = float(self.clip_start), float(self.clip_end)
        p = np.zeros((4, 4))
        if self.type == "ORTHO":
            p[0, 0], p[0, 3] = 2 / (r - l), -(r + l) / (r - l)
            p[1, 1], p[1, 3] = 2 / (t - b), -(t + b) / (t - b)
            p[2, 2], p[2, 3] = -2 / (f - n), -(f + n) / (f - n)
            p[3, 3] = 1.0
        else:
            p[0, 0], p[0, 2] = 2 * n / (r - l), (r + l) / (r - l)
            p[1, 1], p[1, 2] = 2 * n / (t - b), (t + b) / (t - b)
            p[2, 2], p[2, 3] = -(f + n) / (f - n), -2 * f * n / (f - n)
            p[3, 2] = -1.0
        return p

    def view_projection(self) -> np.ndarray:
        """World -> clip: projection_matrix() @ view_matrix()."""
        return self.projection_matrix() @ self.view_matrix()

    # -- points -----------------------------------------------------------------
    def world_to_camera_view(self, points) -> np.ndarray:
        """(M, 3) world points -> (M, 3) of (x, y, depth): x, y in [0, 1] across the image
        (left to right, bottom to top), depth along the view axis; as
        bpy_extras.object_utils.world_to_camera_view."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        v = self.view_matrix()
        c = p @ v[:3, :3].T + v[:3, 3]
        depth = -c[:, 2]
        l, r, b, t = self.viewplane()
        if self.type == "ORTHO":
            x, y = c[:, 0], c[:, 1]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                s = self.clip_start / depth                  # onto the near plane, where the view plane is
            x, y = c[:, 0] * s, c[:, 1] * s
        return np.stack([(x - l) / (r - l), (y - b) / (t - b), depth], axis=1)

    def world_to_pixel(self, points) -> np.ndarray:
        """(M, 3) world points -> (M, 2) continuous pixel coordinates (x right, y *down* from the
        top edge, as rows of render_preview's image): pixel (i, j) spans [i, i+1] x [j, j+1],
        its centre is (i + 0.5, j + 0.5)."""
        w, h = self.pixel_size()
        v = self.world_to_camera_view(points)
        return np.stack([v[:, 0] * w, (1.0 - v[:, 1]) * h], axis=1)
