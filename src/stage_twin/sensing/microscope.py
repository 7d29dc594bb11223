"""The simulated microscope: offscreen images of the sample and image-based
measurement of the stage pose (the "I" rows of Table II).

Camera. ``models/stage.xml`` has a camera "microscope" straight above the
home position of O, looking down (-z), its image x axis along +x_W. It sees
the 600 um tissue core at O on a glass slide and three dark fiducial marks
(radius 40 um) at stage-frame positions (0.5, 0), (0, 0.5), (-0.5, -0.35) mm.
A pinhole camera at height h above the sample plane with vertical field of
view fovy images that plane at

    metres per pixel  s = 2 h tan(fovy / 2) / height_px

(square pixels; 5.00 um/px for h = 50 mm, fovy = 2.75 deg, 480 px: a
2.4 mm field). Pixel (col, row) -- numpy ``image[row, col]``, row 0 at the
top -- looks at the world point

    x_W = x_cam + (col - (width_px - 1) / 2) s
    y_W = y_cam - (row - (height_px - 1) / 2) s

i.e. image rows run along -y_W (``CameraModel.pixel_to_world`` and
``world_to_pixel``).

Measurement. ``find_markers`` thresholds the dark fiducials, labels them
(``skimage.measure.label``) and takes darkness-weighted sub-pixel centroids;
``measure_pose`` matches the markers of an image to those of a reference
image taken at a known pose (home by default) and fits a least-squares
rigid 2D transform (Kabsch), which is the stage displacement: O_W and theta
in the world frame. A frame where the marks are not all in view (or the fit
residual is large) gives NaN, not a guess.

Realism (``params.MicroscopeParams``, off by default: the ideal image).
``Microscope.render`` forms the camera's image from MuJoCo's rendering in
the steps of image formation: a stain texture on the tissue core, fixed to
the stage (``TissueTexture``); vignetting; a Gaussian point-spread function;
photon shot noise and 8-bit quantisation (``form_image``). The measurement
then converts pixels with the scale it believes, (1 + ``scale_error``) times
the true one (``CameraModel.scaled``), while the world keeps the true scale.
Shot noise is seeded: the reference image from the microscope's seed, each
later frame from its own stream, ``measure_result`` from the run's seed
(``frame_seed``), so an I row is reproducible.

Rendering uses ``mujoco.Renderer`` with EGL (``stage_twin`` sets ``MUJOCO_GL=egl`` unless set
otherwise), with shadows and sites turned off so that only the sample shows,
into an offscreen buffer of the image's size; the geoms an opaque box hides
from the whole image (the plates and rails under the glass slide) are not
drawn (``drop_hidden``): no pixel changes, a third less to render.
MuJoCo renders in float32 with the near plane at ``visual/map/znear`` times
the model extent: at h = 50 mm that is ~1e-6 m of depth resolution and well
under a nanometre of position rounding, far below a 5 um pixel.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import threading
import weakref
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from ..geometry import Pose, body_to_world
from ..params import MicroscopeParams

__all__ = [
    "CAMERA_NAME",
    "DEFAULT_SIZE",
    "CameraModel",
    "ImagePose",
    "Microscope",
    "TissueTexture",
    "camera_model",
    "close_all",
    "drop_hidden",
    "find_markers",
    "fit_rigid",
    "form_image",
    "frame_seed",
    "image_pose",
    "mask_outside",
    "measure_pose",
    "measure_result",
    "scene_data",
    "scene_state",
    "stage_point_pixel",
]

CAMERA_NAME = "microscope"
DEFAULT_SIZE = 480
"""Image height and width [px]."""

MARKER_PREFIX = "fiducial"
CORE_GEOM = "tissue_core"
"""The geom of the tissue core (the texture's support)."""
DARK_THRESHOLD = 0.3
"""A pixel darker than this (0..1 grey level) belongs to a fiducial mark."""
MAX_RESIDUAL = 2e-6
"""RMS residual of the rigid marker fit above which a frame is rejected [m]."""
MAX_MARKS = 8
"""A frame with more marks than this is rejected: matching tries every
permutation of the marks (8! = 40320 fits), and more marks than the sample
carries are dark stain or dirt, not fiducials."""


# -- camera model ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraModel:
    """Pinhole model of the down-looking microscope (SI)."""

    height_px: int
    width_px: int
    fovy_deg: float
    camera_xy: tuple[float, float]
    """Where the optical axis meets the sample plane, in {W} [m]."""
    height: float
    """Camera height h above the sample plane [m]."""
    yaw: float = 0.0
    """Angle of the image x axis from x_W [rad] (0 in stage.xml)."""

    @property
    def m_per_px(self) -> float:
        """Pixel scale on the sample plane: 2 h tan(fovy/2) / height_px [m/px]."""
        return 2.0 * self.height * math.tan(math.radians(self.fovy_deg) / 2.0) / self.height_px

    @property
    def um_per_px(self) -> float:
        return self.m_per_px * 1e6

    def scaled(self, factor: float) -> CameraModel:
        """This camera as a measurement sees it that believes the pixel scale
        is ``factor`` times the true one (a calibration error of factor - 1):
        the same camera at ``factor`` times the height, so its ``m_per_px`` is
        ``factor`` times this one's."""
        return dataclasses.replace(self, height=self.height * factor)

    @property
    def field_of_view(self) -> tuple[float, float]:
        """(width, height) of the imaged field [m]."""
        return self.width_px * self.m_per_px, self.height_px * self.m_per_px

    def _centre(self) -> tuple[float, float]:
        return (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0

    def world_to_pixel(self, xy_w) -> np.ndarray:
        """World points (..., 2) [m] on the sample plane -> pixels (..., 2) as (col, row)."""
        d = np.asarray(xy_w, float) - self.camera_xy
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        u = d[..., 0] * c + d[..., 1] * s
        v = -d[..., 0] * s + d[..., 1] * c
        cx, cy = self._centre()
        return np.stack([cx + u / self.m_per_px, cy - v / self.m_per_px], axis=-1)

    def pixel_to_world(self, colrow) -> np.ndarray:
        """Pixels (..., 2) as (col, row) -> world points (..., 2) [m] on the sample plane."""
        p = np.asarray(colrow, float)
        cx, cy = self._centre()
        u = (p[..., 0] - cx) * self.m_per_px
        v = -(p[..., 1] - cy) * self.m_per_px
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.stack([self.camera_xy[0] + u * c - v * s, self.camera_xy[1] + u * s + v * c], axis=-1)


def _id(model: mujoco.MjModel, obj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise ValueError(f"model has no {obj.name[6:].lower()} named {name!r}")
    return i


SCENE_FIELDS = (
    "qpos",
    "mocap_pos",
    "mocap_quat",
    "xpos",
    "xmat",
    "xquat",
    "geom_xpos",
    "geom_xmat",
    "site_xpos",
    "site_xmat",
    "cam_xpos",
    "cam_xmat",
    "light_xpos",
    "light_xdir",
    "ten_length",
    "ten_wrapadr",
    "ten_wrapnum",
    "wrap_obj",
    "wrap_xpos",
)
"""The MjData arrays a frame is made from: what ``mjv_updateScene`` reads with the
microscope's options (bodies, geoms, sites, tendons, cameras, lights; MuJoCo's
``mjv_addGeoms``) and what ``texture_factor`` reads (the core geom's pose). A model
with rangefinder sensors or flexes would also need ``sensordata`` and
``flexvert_xpos``; the stage's models have neither."""


def scene_state(data: mujoco.MjData) -> bytes:
    """``data``'s ``SCENE_FIELDS``, their bytes one after the other: all a frame of its
    state needs (a few kB; one bytes object pickles in microseconds, twenty arrays
    in ~80 us)."""
    return b"".join([getattr(data, name).tobytes() for name in SCENE_FIELDS])


def scene_data(model: mujoco.MjModel, state: bytes, out: mujoco.MjData | None = None) -> mujoco.MjData:
    """An MjData (``out``, or a new one of ``model``) holding ``state``
    (``scene_state`` of an MjData of the same model): it renders and measures as
    the MjData the state was taken from."""
    data = mujoco.MjData(model) if out is None else out
    arrays = [getattr(data, name) for name in SCENE_FIELDS]
    size = sum(a.nbytes for a in arrays)
    if size != len(state):
        raise ValueError(f"scene state of {len(state)} bytes is not one of this model ({size} bytes)")
    at = 0
    for a in arrays:
        a[...] = np.frombuffer(state, a.dtype, a.size, at).reshape(a.shape)
        at += a.nbytes
    return data


def _home_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    if key >= 0:
        mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    return data


def camera_model(
    model: mujoco.MjModel,
    height_px: int = DEFAULT_SIZE,
    width_px: int | None = None,
    camera: str = CAMERA_NAME,
    plane_z: float | None = None,
) -> CameraModel:
    """The camera model of ``camera`` in ``model`` at the home pose.

    ``plane_z``: height of the imaged plane [m]; default the site "sample"
    (the top of the tissue core and the marks). The camera must look
    straight down (its optical axis along -z_W).
    """
    width_px = height_px if width_px is None else width_px
    data = _home_data(model)
    cid = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    xmat = data.cam_xmat[cid].reshape(3, 3)  # columns: camera x, y, z (z points backwards)
    if xmat[2, 2] < 1.0 - 1e-9:
        raise ValueError(f"camera {camera!r} does not look straight down (axis {-xmat[:, 2]})")
    if plane_z is None:
        plane_z = float(data.site_xpos[_id(model, mujoco.mjtObj.mjOBJ_SITE, "sample")][2])
    pos = data.cam_xpos[cid]
    h = float(pos[2] - plane_z)
    if not h > 0:
        raise ValueError(f"camera {camera!r} is not above the sample plane (h = {h} m)")
    return CameraModel(
        height_px=int(height_px),
        width_px=int(width_px),
        fovy_deg=float(model.cam_fovy[cid]),
        camera_xy=(float(pos[0]), float(pos[1])),
        height=h,
        yaw=math.atan2(xmat[1, 0], xmat[0, 0]),
    )


def stage_point_pixel(camera: CameraModel, pose: Pose, point_b=(0.0, 0.0)) -> np.ndarray:
    """Pixel (col, row) of a stage point given in the paper's body frame {B}
    (Eq. 29: [x_W, y_W] = R_B^W [x_B, y_B] + O_W); default the sample at O."""
    return camera.world_to_pixel(body_to_world(pose, point_b))


def mask_outside(image: np.ndarray, camera: CameraModel, radius: float) -> np.ndarray:
    """A copy of ``image`` with every pixel farther than ``radius`` [m] from the
    optical axis set to white (a circular region of interest)."""
    return _whiten(image, _outside(image.shape[:2], camera, radius))


def _outside(shape: tuple[int, ...], camera: CameraModel, radius: float) -> np.ndarray:
    """Mask of the pixels of an image of ``shape`` farther than ``radius`` [m] from the optical axis."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    return np.hypot(cols - cx, rows - cy) * camera.m_per_px > radius


def _whiten(image: np.ndarray, outside: np.ndarray) -> np.ndarray:
    out = np.array(image, copy=True)
    out[outside] = 255 if out.dtype == np.uint8 else 1.0
    return out


# -- marker detection and fitting -----------------------------------------------------------
def _levels(image: np.ndarray) -> tuple[np.ndarray, float | None]:
    """The grey level of ``image`` as (values, scale): grey = values * scale,
    or the values themselves with scale None. For 8-bit RGB the values are
    R + G + B in uint16, summed from the three channel views (the same sums as
    ``img[..., :3].sum(axis=-1, dtype=np.uint16)``, several times faster)."""
    img = np.asarray(image)
    if img.ndim == 3:
        if img.dtype == np.uint8:
            if img.shape[-1] < 3:
                return img[..., :3].sum(axis=-1, dtype=np.uint16), 1.0 / 765.0
            s = img[..., 0].astype(np.uint16)
            s += img[..., 1]
            s += img[..., 2]
            return s, 1.0 / 765.0
        return img[..., :3].mean(axis=-1, dtype=np.float64), None
    return (img, 1.0 / 255.0) if img.dtype == np.uint8 else (img.astype(np.float64), None)


def _grey(image: np.ndarray) -> np.ndarray:
    """Grey level 0..1 (float64) of each pixel: the mean of R, G, B."""
    values, scale = _levels(image)
    return values if scale is None else values * scale


@functools.lru_cache(maxsize=64)
def _level_threshold(scale: float, threshold: float, top: int) -> int:
    """The integer k with (i * scale < threshold) == (i < k) for integers i in
    [0, top]: the count of those below (a prefix, the products rising with i)."""
    return int(np.count_nonzero(np.arange(top + 1) * scale < threshold))


def _dark(image: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(mask of grey < ``threshold``, values, scale) of ``image`` (``_levels``):
    with integer levels compared as integers, the same mask as ``_grey(image) <
    threshold`` without forming the float image."""
    values, scale = _levels(image)
    if scale is None:
        return values < threshold, values, None
    top = int(np.iinfo(values.dtype).max)
    k = _level_threshold(scale, float(threshold), top)
    return (values < k if k <= top else np.ones(values.shape, bool)), values, scale


def find_markers(
    image: np.ndarray, marker_radius_px: float | None = None, threshold: float = DARK_THRESHOLD
) -> np.ndarray:
    """Sub-pixel centroids (N, 2) as (col, row) of the dark round marks in ``image``.

    Dark blobs (grey < ``threshold``) that do not touch the border and, when
    ``marker_radius_px`` is given, whose area is within a factor 2 of
    pi r^2; the centroid is weighted by darkness below the local background
    over the blob grown by 2 px, so anti-aliased edge pixels count too.

    Only the rectangle around the dark pixels (plus the 3 px margin a blob's
    window takes) is labelled: outside it there is nothing to label, and
    labels are numbered in raster order, which a sub-rectangle keeps, so the
    blobs and their order are those of labelling the whole image.
    """
    from skimage.measure import label, regionprops

    mask, values, scale = _dark(image, threshold)
    grey = (lambda v: v) if scale is None else (lambda v: v * scale)  # of a window of values
    h, w = mask.shape
    pad = 3
    dark_rows = np.flatnonzero(mask.any(axis=1))
    if len(dark_rows) == 0:
        return np.empty((0, 2))
    dark_cols = np.flatnonzero(mask.any(axis=0))
    wr, wc = max(int(dark_rows[0]) - pad, 0), max(int(dark_cols[0]) - pad, 0)
    lab = label(
        mask[wr : min(int(dark_rows[-1]) + 1 + pad, h), wc : min(int(dark_cols[-1]) + 1 + pad, w)],
        connectivity=2,
    )
    out = []
    for reg in regionprops(lab):
        r0, c0, r1, c1 = reg.bbox
        r0, c0, r1, c1 = r0 + wr, c0 + wc, r1 + wr, c1 + wc  # in the image
        if r0 == 0 or c0 == 0 or r1 == h or c1 == w:
            continue
        if marker_radius_px is not None:
            expected = math.pi * marker_radius_px**2
            if not expected / 2 <= reg.area <= expected * 2:
                continue
        ra, ca = max(r0 - pad, 0), max(c0 - pad, 0)
        rb, cb = min(r1 + pad, h), min(c1 + pad, w)
        win = grey(values[ra:rb, ca:cb])
        blob = lab[ra - wr : rb - wr, ca - wc : cb - wc] == reg.label
        grown = _dilate(blob, _DISK2)
        ring = _dilate(grown, _DISK1) & ~grown
        bg = float(np.median(win[ring])) if ring.any() else float(np.median(grey(values)))
        wts = np.clip(bg - win, 0.0, None) * grown
        total = wts.sum()
        if total <= 0:
            continue
        rr, cc = np.mgrid[ra:rb, ca:cb]
        out.append(((wts * cc).sum() / total, (wts * rr).sum() / total))
    return np.array(out, float).reshape(-1, 2)


def _dilate(mask: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, structure=footprint)


def _disk(radius: int) -> np.ndarray:
    """``skimage.morphology.disk(radius)``: pixels within ``radius`` of the centre."""
    r = np.arange(-radius, radius + 1)
    return (r[:, None] ** 2 + r[None, :] ** 2 <= radius**2).astype(np.uint8)


_DISK1, _DISK2 = _disk(1), _disk(2)


def fit_rigid(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Least-squares rotation phi and translation t with dst ~ R(phi) src + t
    (Kabsch, no scaling). Returns (phi [rad], t, RMS residual)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    # 2D Kabsch: phi = atan2(sum cross, sum dot).
    phi = math.atan2(
        float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
        float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])),
    )
    c, s = math.cos(phi), math.sin(phi)
    rot = np.array([[c, -s], [s, c]])
    t = cd - rot @ cs
    res = float(np.sqrt(np.mean(np.sum((src @ rot.T + t - dst) ** 2, axis=1))))
    return phi, t, res


@dataclass(frozen=True)
class ImagePose:
    """Stage pose measured from an image (SI; NaN when the frame was rejected)."""

    x: float
    y: float
    theta: float
    residual: float
    """RMS residual of the marker fit [m]."""
    markers: int
    """Marks found in the image."""
    reason: str = ""
    """Why the frame was rejected ("" when valid)."""
    pixels: Any = field(default=None, compare=False, repr=False)
    """Centroids (N, 2) as (col, row) of the marks found in the image."""

    @property
    def valid(self) -> bool:
        return not self.reason

    def to_user(self) -> list[float]:
        """[x_um, y_um, theta_deg]."""
        return [self.x * 1e6, self.y * 1e6, math.degrees(self.theta)]

    def as_pose(self) -> Pose:
        return Pose(self.x, self.y, self.theta)


def _invalid(n: int, reason: str, res: float = math.nan, pixels=None) -> ImagePose:
    return ImagePose(math.nan, math.nan, math.nan, res, n, reason, pixels)


def measure_pose(
    reference: np.ndarray,
    image: np.ndarray,
    camera: CameraModel,
    reference_pose: Pose = Pose(0.0, 0.0, 0.0),
    marker_radius_px: float | None = None,
    max_residual: float = MAX_RESIDUAL,
    expected: int | None = None,
) -> ImagePose:
    """Stage pose (O_W, theta) from ``image``, given a ``reference`` image (or
    its marker centroids, an (N, 2) array) taken at ``reference_pose``.
    ``expected``: the number of fiducials on the sample; a reference or frame
    with another count is rejected (dark stain taken for a mark)."""
    ref_px = (
        np.asarray(reference, float)
        if np.asarray(reference).ndim == 2 and np.asarray(reference).shape[1] == 2
        else find_markers(reference, marker_radius_px)
    )
    cur_px = find_markers(image, marker_radius_px)
    n = len(cur_px)
    if len(ref_px) < 2:
        return _invalid(n, f"reference image shows {len(ref_px)} marks (need >= 2)", pixels=cur_px)
    if expected is not None and len(ref_px) != expected:
        return _invalid(
            n, f"reference image shows {len(ref_px)} marks, the sample has {expected}", pixels=cur_px
        )
    if expected is not None and n > expected:
        return _invalid(n, f"{n} marks found, the sample has {expected}", pixels=cur_px)
    if len(ref_px) > MAX_MARKS:
        return _invalid(n, f"reference image shows {len(ref_px)} marks (at most {MAX_MARKS})", pixels=cur_px)
    if n != len(ref_px):
        return _invalid(n, f"{n} of {len(ref_px)} marks in view", pixels=cur_px)
    ref_w, cur_w = camera.pixel_to_world(ref_px), camera.pixel_to_world(cur_px)
    best: tuple[float, np.ndarray, float] | None = None
    for perm in itertools.permutations(range(n)):
        fit = fit_rigid(ref_w, cur_w[list(perm)])
        if best is None or fit[2] < best[2]:
            best = fit
    assert best is not None  # n >= 3 marks: at least one permutation
    phi, t, res = best
    if not res <= max_residual:
        return _invalid(
            n, f"marker fit residual {res * 1e6:.2f} um > {max_residual * 1e6:.2f} um", res, cur_px
        )
    c, s = math.cos(phi), math.sin(phi)
    o = t + np.array([[c, -s], [s, c]]) @ [reference_pose.x, reference_pose.y]
    theta = math.remainder(reference_pose.theta + phi, 2 * math.pi)
    return ImagePose(float(o[0]), float(o[1]), theta, res, n, "", cur_px)


# -- image formation (MicroscopeParams) ------------------------------------------------------
def frame_seed(seed: int) -> np.random.SeedSequence:
    """Seed of the microscope frame of the run with ``seed``: the fifth child of
    its SeedSequence (``run_move`` uses the first four), so the shot noise of
    an I row is reproducible and independent of the run's other streams."""
    return np.random.SeedSequence(seed, spawn_key=(4,))


class TissueTexture:
    """The stain of the tissue core as a brightness factor fixed to the stage.

    The optical density is a Gaussian random field of unit variance, a sum of
    ``N_MODES`` plane waves with random directions and phases and wavelengths
    log-uniform in [feature, 4 feature] (``MicroscopeParams.tissue_feature``),
    seeded by ``texture_seed``; the transmitted brightness is
    exp(c g - c^2 / 2): log-normal, mean 1, relative std about c
    (``tissue_contrast``). Evaluated at points of the core's own frame, so
    it moves and turns with the stage.
    """

    N_MODES = 64

    def __init__(self, params: MicroscopeParams):
        self.contrast = params.tissue_contrast
        rng = np.random.default_rng(np.random.SeedSequence(params.texture_seed))
        n = self.N_MODES
        wavelength = params.tissue_feature * 4.0 ** rng.random(n)
        direction = rng.uniform(0.0, 2 * math.pi, n)
        k = 2 * math.pi / wavelength
        self.k = np.stack([k * np.cos(direction), k * np.sin(direction)], axis=-1)  # (n, 2) [rad/m]
        self.phase = rng.uniform(0.0, 2 * math.pi, n)

    def field(self, local: np.ndarray) -> np.ndarray:
        """The unit-variance density field g at points (..., 2) of the core's frame [m]."""
        arg = local @ self.k.T + self.phase
        return math.sqrt(2.0 / self.N_MODES) * np.cos(arg).sum(axis=-1)

    def factor(self, local: np.ndarray) -> np.ndarray:
        """Brightness factor exp(c g - c^2 / 2) at points (..., 2) of the core's frame [m]."""
        c = self.contrast
        return np.exp(c * self.field(local) - 0.5 * c * c)


def form_image(
    rendered: np.ndarray,
    params: MicroscopeParams,
    rng: np.random.Generator | None = None,
    texture: np.ndarray | None = None,
) -> np.ndarray:
    """The camera's 8-bit RGB image from MuJoCo's rendering, in the steps of
    image formation (``MicroscopeParams``): times the sample's ``texture``
    (a brightness factor per pixel, or None), times the vignetting
    1 - v (r / r_corner)^2, blurred by a Gaussian of ``blur`` px, with
    Poisson shot noise of ``photons`` at full scale (needs ``rng``), then
    rounded to 8 bits. With every option off it returns ``rendered`` itself."""
    if not params.enabled:
        return rendered
    x = np.asarray(rendered, np.float64) * (1.0 / 255.0)
    if texture is not None:
        x = x * texture[..., None]
    h, w = x.shape[:2]
    if params.vignetting > 0:
        rr, cc = np.mgrid[0:h, 0:w]
        r2 = (rr - (h - 1) / 2.0) ** 2 + (cc - (w - 1) / 2.0) ** 2
        x = x * (1.0 - params.vignetting * r2 / r2.max())[..., None]
    if params.blur > 0:
        from scipy.ndimage import gaussian_filter

        x = gaussian_filter(x, sigma=(params.blur, params.blur, 0.0), mode="nearest")
    if params.photons > 0:
        if rng is None:
            raise ValueError("shot noise needs a random generator (rng)")
        x = rng.poisson(np.clip(x, 0.0, None) * params.photons) / params.photons
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


# -- the microscope -------------------------------------------------------------------------
def _check_gl_backend() -> None:
    """Refuse, as a Python error, what would abort the process: MuJoCo picks its
    OpenGL backend when it is first imported, so a script that imports mujoco
    before stage_twin (which sets MUJOCO_GL=egl) gets GLFW, and GLFW with no
    display kills the process from C when the renderer starts."""
    import os
    import sys

    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # another mujoco layout: nothing to check
        return
    backend = getattr(getattr(gl_context, "GLContext", None), "__module__", "")
    if backend == "mujoco.glfw" and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise RuntimeError(
            "MuJoCo chose GLFW for rendering but there is no display: import stage_twin before "
            "mujoco, or set MUJOCO_GL=egl in the environment"
        )


_G = mujoco.mjtGeom
_BOX, _CYLINDER, _CAPSULE, _SPHERE = (
    int(t) for t in (_G.mjGEOM_BOX, _G.mjGEOM_CYLINDER, _G.mjGEOM_CAPSULE, _G.mjGEOM_SPHERE)
)
HIDDEN_MARGIN = 1e-5
"""How much farther [m] than an occluding face a geom must lie for ``drop_hidden``."""


def drop_hidden(scene: mujoco.MjvScene, aspect: float) -> int:
    """Drop (type ``mjGEOM_NONE``, which ``mjr_render`` does not draw) the geoms of
    ``scene`` that an opaque box hides from the whole image: a box face towards
    the camera that the four corner rays of the view all pass through (so every
    ray of the image does, the face being flat and convex) hides every geom
    wholly farther than the face's farthest corner point (by ``HIDDEN_MARGIN``).
    Their fragments would all fail the depth test or be overdrawn, so the image
    is the same, pixel for pixel; the renderer is spared filling them (for the
    microscope, the plates, rails and carriages under the glass slide or the
    stage plate: about a third of a frame's cost). The view is the mono camera
    ``mjr_render`` draws with (the mean of the scene's two), 1 % wider, with
    ``aspect`` the image's width / height; perspective cameras without
    distortion only (else, and for transparent geoms and types other than box,
    cylinder, capsule and sphere, nothing is dropped). Returns how many geoms
    were dropped."""
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    n = scene.ngeom
    if n == 0 or cam.orthographic or cam.projection != 0 or any(cam.distortion) or not cam.frustum_near > 0:
        return 0
    near = float(cam.frustum_near)
    bottom, top = float(cam.frustum_bottom), float(cam.frustum_top)
    half_x, half_y = 0.505 * aspect * (top - bottom), 0.505 * (top - bottom)  # 1 % wider than the view
    mid_x, mid_y = float(cam.frustum_center), 0.5 * (top + bottom)
    eye = np.asarray(cam.pos, np.float64)
    forward = np.asarray(cam.forward, np.float64)
    up = np.asarray(cam.up, np.float64)
    right = np.cross(forward, up)
    rays = np.array(  # (4, 3): directions of the corner rays, at unit depth
        [
            forward + (mid_x + sx * half_x) / near * right + (mid_y + sy * half_y) / near * up
            for sx in (-1.0, 1.0)
            for sy in (-1.0, 1.0)
        ]
    )
    geoms = [scene.geoms[i] for i in range(n)]
    kind = np.array([g.type for g in geoms])
    opaque = np.array([g.rgba[3] >= 1.0 for g in geoms])
    pos = np.array([g.pos for g in geoms], np.float64)  # (n, 3)
    axes = (
        np.array([g.mat for g in geoms], np.float64).reshape(n, 3, 3).transpose(0, 2, 1)
    )  # rows: local x, y, z
    size = np.array([g.size for g in geoms], np.float64)
    facing = axes @ forward  # (n, 3): local axis . forward
    # occluders: opaque boxes; their face most square to the view, towards the camera
    boxes = np.flatnonzero((kind == _BOX) & opaque)
    k = np.argmax(np.abs(facing[boxes]), axis=1)
    normal = axes[boxes, k] * -np.sign(facing[boxes, k])[:, None]  # (b, 3) outward, towards the camera
    face = pos[boxes] + size[boxes, k, None] * normal
    across = rays @ normal.T  # (4, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.einsum("bj,bj->b", face - eye, normal) / across  # (4, b) along each ray
    hit = eye + depth[..., None] * rays[:, None, :] - pos[boxes]  # (4, b, 3) from the box centre
    local = np.abs(np.einsum("rbj,bij->rbi", hit, axes[boxes]))  # (4, b, 3) in the box's axes
    inside = local <= size[boxes]
    inside[:, np.arange(len(boxes)), k] = True  # the face's own axis: on the face
    covers = np.all((across < 0) & (depth > 0) & np.all(inside, axis=2), axis=0)
    if not covers.any():
        return 0
    hidden_beyond = float(np.max(depth[:, covers], axis=0).min()) + HIDDEN_MARGIN
    # the least depth of each geom (box: support along forward; cylinder, capsule: axis + radius)
    a = np.abs(facing)
    reach = np.full(n, np.inf)
    reach[kind == _BOX] = np.einsum("nj,nj->n", a, size)[kind == _BOX]
    side = size[:, 0] * np.sqrt(np.clip(1.0 - a[:, 2] ** 2, 0.0, None))
    reach[kind == _CYLINDER] = (a[:, 2] * size[:, 2] + side)[kind == _CYLINDER]
    reach[kind == _CAPSULE] = (a[:, 2] * size[:, 2] + size[:, 0])[kind == _CAPSULE]
    reach[kind == _SPHERE] = size[kind == _SPHERE, 0]
    nearest = (pos - eye) @ forward - reach
    drop = np.flatnonzero(opaque & (nearest > hidden_beyond))
    for i in drop:
        geoms[i].type = _G.mjGEOM_NONE
    return len(drop)


def _renderer(model: mujoco.MjModel, height_px: int, width_px: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` whose offscreen buffer is the image's size, not the
    model's ``visual/global offwidth, offheight`` (640 in stage.xml; set for this
    call only): the same pixels (the image is drawn from the buffer's corner
    either way), less to clear and resolve per frame."""
    vis = model.vis.global_
    with _RENDERER_LOCK:  # microscopes on one model may be made on two threads (the recorder's)
        saved = vis.offwidth, vis.offheight
        vis.offwidth, vis.offheight = width_px, height_px
        try:
            return mujoco.Renderer(model, height_px, width_px)
        finally:
            vis.offwidth, vis.offheight = saved


_RENDERER_LOCK = threading.Lock()


class Microscope:
    """One offscreen renderer on a model's "microscope" camera, with the
    reference image at the home pose (rendered once, lazily).

    ``params`` (``MicroscopeParams``; default the ideal image) says how the
    camera forms its image and which pixel scale the measurement believes;
    ``seed`` seeds the shot noise: the reference image from its first child,
    the frames ``render`` takes without an ``rng`` from its second.

    Use as a context manager or call ``close()``; cheap to reuse: create one
    per model and call ``render``/``measure`` as often as needed.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        height_px: int = DEFAULT_SIZE,
        width_px: int | None = None,
        camera: str = CAMERA_NAME,
        params: MicroscopeParams | None = None,
        seed: int | np.random.SeedSequence = 0,
        roi: float | None = None,
    ):
        """``roi``: measure only the marks within this distance [m] of the image
        centre (``mask_outside``), e.g. the marks of the one core in view when a
        slide carries several (``study.tour``); None: the whole image."""
        width_px = height_px if width_px is None else width_px
        self.params = params if params is not None else MicroscopeParams()
        self.params.validate()
        self.model = model
        self.roi = roi
        self.camera_name = camera
        self.camera = camera_model(model, height_px, width_px, camera)
        """The true camera (what the world images)."""
        e = self.params.scale_error
        self.believed = self.camera if e == 0 else self.camera.scaled(1.0 + e)
        """The camera as the measurement believes it (``MicroscopeParams.scale_error``)."""
        radii = [
            float(model.geom_size[i][0])
            for i in range(model.ngeom)
            if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "").startswith(MARKER_PREFIX)
        ]
        self.marker_radius_px = (float(np.mean(radii)) / self.believed.m_per_px) if radii else None
        self.n_markers = len(radii)
        self._core = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, CORE_GEOM)
        self.texture = (
            TissueTexture(self.params) if self.params.tissue_contrast > 0 and self._core >= 0 else None
        )
        """The stain of the core (None: the flat disc)."""
        self._reference: np.ndarray | None = None
        self._reference_image: np.ndarray | None = None
        self.reseed(seed)
        _check_gl_backend()
        self._renderer: mujoco.Renderer | None = _renderer(model, height_px, width_px)
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0
        self._outside: np.ndarray | None = None
        """Mask of the pixels outside the roi (``_view``)."""

    def reseed(self, seed: int | np.random.SeedSequence) -> None:
        """Start over with ``seed``, as a new Microscope of it would (its reference
        image's shot noise and its frames' stream), keeping the renderer: its GL
        context and first frame cost ~150 ms on a software renderer. The ideal image
        has no noise, so its reference is kept."""
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        ref_seed, frame_seed_ = seq.spawn(2)
        self._reference_rng = np.random.default_rng(ref_seed)
        self._frame_rng = np.random.default_rng(frame_seed_)
        if self.params.enabled:
            self._reference = self._reference_image = None

    def render_ideal(self, data: mujoco.MjData) -> np.ndarray:
        """MuJoCo's RGB rendering (height_px, width_px, 3) uint8 of ``data``: the ideal image."""
        if self._renderer is None:
            raise RuntimeError("microscope is closed")
        r = self._renderer
        r.update_scene(data, camera=self.camera_name, scene_option=self._option)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        drop_hidden(r.scene, r.width / r.height)
        return r.render()  # a new array each call

    def texture_factor(self, data: mujoco.MjData) -> np.ndarray | None:
        """Brightness factor of each pixel from the core's stain (None without
        texture): the ``TissueTexture`` at the pixel's point of the core's frame
        (from the core geom's pose in ``data``), blended over the core's edge
        by the pixel's coverage; 1 off the core."""
        if self.texture is None:
            return None
        cam = self.camera
        out = np.ones((cam.height_px, cam.width_px))
        centre = data.geom_xpos[self._core][:2]
        axes = data.geom_xmat[self._core].reshape(3, 3)[:2, :2]  # columns: the core's x, y in {W}
        radius = float(self.model.geom_size[self._core][0])
        rad_px = radius / cam.m_per_px + 2.0
        col, row = cam.world_to_pixel(centre)
        r0, r1 = max(int(row - rad_px), 0), min(int(row + rad_px) + 2, cam.height_px)
        c0, c1 = max(int(col - rad_px), 0), min(int(col + rad_px) + 2, cam.width_px)
        if r0 >= r1 or c0 >= c1:
            return out
        rr, cc = np.mgrid[r0:r1, c0:c1]
        world = cam.pixel_to_world(np.stack([cc, rr], axis=-1))
        local = (world - centre) @ axes  # [m] in the core's frame
        dist = np.hypot(local[..., 0], local[..., 1])
        cover = np.clip((radius - dist) / cam.m_per_px + 0.5, 0.0, 1.0)
        out[r0:r1, c0:c1] = 1.0 + cover * (self.texture.factor(local) - 1.0)
        return out

    def render(self, data: mujoco.MjData, rng: np.random.Generator | None = None) -> np.ndarray:
        """The camera's RGB image (height_px, width_px, 3) uint8 of the current
        state of ``data`` (``form_image``; the ideal rendering when
        ``params`` are the defaults). ``rng``: the shot noise's generator
        (default the microscope's frame stream)."""
        img = self.render_ideal(data)
        if not self.params.enabled:
            return img
        rng = self._frame_rng if rng is None else rng
        return form_image(img, self.params, rng, self.texture_factor(data))

    @property
    def reference_image(self) -> np.ndarray:
        """The image at the home pose (keyframe "home")."""
        if self._reference_image is None:
            self._reference_image = self.render(_home_data(self.model), self._reference_rng)
            self._reference = find_markers(self._view(self._reference_image), self.marker_radius_px)
        return self._reference_image

    @property
    def reference_markers(self) -> np.ndarray:
        self.reference_image  # noqa: B018 (renders it once)
        assert self._reference is not None
        return self._reference

    def _view(self, image: np.ndarray) -> np.ndarray:
        """``image`` as measured: ``mask_outside`` the roi (its mask made once per image size)."""
        if self.roi is None:
            return image
        shape = image.shape[:2]
        if self._outside is None or self._outside.shape != shape:
            self._outside = _outside(shape, self.camera, self.roi)
        return _whiten(image, self._outside)

    def measure_image(self, image: np.ndarray, reference_pose: Pose = Pose(0.0, 0.0, 0.0)) -> ImagePose:
        """Stage pose from an image, against the home reference image, with the
        pixel scale the measurement believes; the marks in view show as they are
        with the stage at ``reference_pose`` (home: the marks at O; with several
        cores on the slide, the pose that puts the core in view where the one at
        O is at home)."""
        return measure_pose(
            self.reference_markers,
            self._view(image),
            self.believed,
            reference_pose=reference_pose,
            marker_radius_px=self.marker_radius_px,
            expected=None if self.roi is not None else (self.n_markers or None),  # roi: a subset in view
        )

    def measure(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator | None = None,
        reference_pose: Pose = Pose(0.0, 0.0, 0.0),
    ) -> tuple[ImagePose, np.ndarray]:
        """Render ``data`` and measure it: (pose, image)."""
        img = self.render(data, rng)
        return self.measure_image(img, reference_pose), img

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Microscope:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_by_twin: weakref.WeakKeyDictionary[Any, Microscope] = weakref.WeakKeyDictionary()
_shared: dict[Any, Any] = {}
"""Twins of ``measure_result``, one per TwinParams."""


def microscope_for(twin: Any, height_px: int = DEFAULT_SIZE) -> Microscope:
    """The cached Microscope of a Twin, with the twin's ``MicroscopeParams``
    (one renderer per Twin and image size; closed when the Twin is garbage
    collected or by ``close_all``)."""
    scope = _by_twin.get(twin)
    if scope is None or scope._renderer is None or scope.camera.height_px != height_px:
        if scope is not None:
            scope.close()
        params = getattr(getattr(twin, "params", None), "microscope", None)
        scope = Microscope(twin.model, height_px, params=params)
        _by_twin[twin] = scope
        weakref.finalize(twin, scope.close)
    return scope


def image_pose(
    twin: Any, height_px: int = DEFAULT_SIZE, rng: np.random.Generator | None = None
) -> tuple[float, float, float]:
    """(x_um, y_um, theta_deg) of O measured from a microscope image of the
    current state of ``twin`` against the home reference (NaN if the marks
    are not all in view); ``rng``: the frame's shot noise (``Microscope.render``)."""
    x, y, th = microscope_for(twin, height_px).measure(twin.data, rng)[0].to_user()
    return x, y, th


def measure_result(result: Any, height_px: int = DEFAULT_SIZE) -> tuple[float, float, float]:
    """Image measurement (x_um, y_um, theta_deg) of the final true pose of a
    ``MoveResult``: places a Twin with the run's parameters (cached per
    parameter set) there with ``Twin.set_pose`` and measures it, for the "I"
    row of Table II. The image is formed as ``TwinParams.microscope`` says,
    its shot noise seeded from the run's seed (``frame_seed``)."""
    from ..params import TwinParams
    from ..plant.twin import Twin

    config = getattr(result, "config", None)
    params = config.twin if config is not None else TwinParams()
    twin = _shared.get(params)
    if twin is None:
        twin = _shared[params] = Twin(params)
    twin.set_pose(Pose(*map(float, result.final_true)))
    seed = getattr(result, "seed", 0)
    return image_pose(twin, height_px, np.random.default_rng(frame_seed(seed)))


def close_all() -> None:
    """Close every cached renderer."""
    for scope in list(_by_twin.values()):
        scope.close()
    _by_twin.clear()
    _shared.clear()
