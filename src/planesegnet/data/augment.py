"""Training augmentation, applied consistently to the image, the plane masks, the boxes, depth and plane normals.

    sample = augment_sample(sample, rng, cfg=AugmentConfig(), input_size=(240, 320))   # training
    sample = letterbox_sample(sample, input_size=(240, 320))                             # no augmentation

Geometry (expand = zoom out, SSD random crop, mirror, the final letterbox to the network input, and optionally an
in-plane rotation about the content's centre, a camera rolled about its optical axis) is composed into ONE affine
map from source to input pixels and applied in one resampling: nothing is ever materialised at
the expanded size, the output is written at input resolution only, and image, masks and depth share the same map
exactly. Photometric distortion, the paper's motion blur and Gaussian noise act afterwards, at input resolution
(so the blur length and noise level are in network-input pixels, whatever the source resolution).

Boxes are never transformed on their own: after the warp they are recomputed as the tight boxes of the warped
masks, so they cannot drift from the masks (a crop that cuts an L-shaped plane leaves a box that is tight again,
which clipping the old box would not give). Planes whose mask falls below ``min_instance_area_px`` are dropped.

Coordinates are continuous: pixel (i, j) covers [j, j+1) × [i, i+1) and its centre is (j + 0.5, i + 0.5), the
convention of ``planesegnet.ops.masks``.

All randomness comes from the ``rng`` passed in; the dataset derives it from (seed, epoch, index), so a sample's
augmentation does not depend on worker processes or on where a run was resumed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import cv2
import numpy as np

from ..config import AugmentConfig
from ..ops.letterbox import Letterbox, letterbox_image

#: OpenCV resamples at most this many channels in one call
_CV_MAX_CHANNELS = 512
#: below this scale the image is first shrunk with area averaging (warpAffine's bilinear taps alias)
_PRESHRINK_BELOW = 0.75


@dataclass(frozen=True)
class PlaneSample:
    """One image and its planes. N = number of planes, H × W = image size.

    image (H, W, 3) uint8 RGB; masks (N, H, W) bool; boxes (N, 4) float32 xyxy pixels (tight boxes of the masks,
    x2/y2 exclusive); labels (N,) int64 in 1..C; planes (N, 4) float32 [nx, ny, nz, d] camera frame (NaN rows where
    unknown); depth (H, W) float32 metres (0 = missing) or None; content (x1, y1, x2, y2) int: the part of the
    image holding picture content, the rest is padding (the whole image for a source sample); ignore (H, W) bool:
    where the losses neither reward nor punish anything (iscrowd regions), or None where there is none;
    mask_ignore (H, W) bool: the mask loss's ignore pixels where they differ from ``ignore`` (some kinds of ignore
    region are background for masks: ``PlaneDataset(mask_background=...)``), else None.
    """
    image: np.ndarray
    masks: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    planes: np.ndarray
    depth: Optional[np.ndarray] = None
    content: tuple = ()
    image_id: int = -1
    file_name: str = ""
    ignore: Optional[np.ndarray] = None
    mask_ignore: Optional[np.ndarray] = None

    def __post_init__(self):
        if not self.content:
            h, w = self.image.shape[:2]
            object.__setattr__(self, "content", (0, 0, w, h))

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    def select(self, keep: np.ndarray) -> "PlaneSample":
        """The planes where ``keep`` (N,) bool is True."""
        return replace(self, masks=self.masks[keep], boxes=self.boxes[keep], labels=self.labels[keep],
                       planes=self.planes[keep])


# ---------------------------------------------------------------------------------------------- geometry
def tight_boxes(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) bool -> (N, 4) float32 xyxy, x2/y2 exclusive (pixel edges); an empty mask gives zeros."""
    n = masks.shape[0]
    if n == 0:
        return np.zeros((0, 4), np.float32)
    rows = masks.any(axis=2)  # (N, H)
    cols = masks.any(axis=1)  # (N, W)
    nonempty = rows.any(axis=1)
    y1 = rows.argmax(axis=1)
    y2 = rows.shape[1] - rows[:, ::-1].argmax(axis=1)
    x1 = cols.argmax(axis=1)
    x2 = cols.shape[1] - cols[:, ::-1].argmax(axis=1)
    boxes = np.stack([x1, y1, x2, y2], axis=1).astype(np.float32)
    boxes[~nonempty] = 0
    return boxes


@dataclass(frozen=True)
class Geometry:
    """u = sx·x + tx, v = sy·y + ty from source to output pixel coordinates (continuous), and the output size;
    sx < 0 is a mirror. Then, if ``angle`` ≠ 0, (u, v) is rotated by R(angle) = [[cos, -sin], [sin, cos]] about
    (cx, cy): on screen (v down) a positive angle turns the picture clockwise, as rolling the camera
    counter-clockwise about its optical axis does."""
    sx: float
    sy: float
    tx: float
    ty: float
    out_height: int
    out_width: int
    angle: float = 0.0
    cx: float = 0.0
    cy: float = 0.0

    @property
    def mirrored(self) -> bool:
        return self.sx < 0

    @property
    def rotation(self) -> np.ndarray:
        """(2, 2) R(angle)"""
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.array([[c, -s], [s, c]], dtype=np.float64)

    def affine(self) -> np.ndarray:
        """(2, 3) [A | t]: output = A · source + t, continuous pixel coordinates."""
        r = self.rotation
        centre = np.array([self.cx, self.cy])
        a = r @ np.diag([self.sx, self.sy])
        t = r @ (np.array([self.tx, self.ty]) - centre) + centre
        return np.concatenate([a, t[:, None]], axis=1)

    def opencv_matrix(self, pre_scale_x: float = 1.0, pre_scale_y: float = 1.0) -> np.ndarray:
        """2 × 3 matrix for cv2.warpAffine, whose pixel centres sit at integer coordinates: x_cv = x - 0.5.
        pre_scale: the source was resized by these factors first."""
        m = self.affine()
        a = m[:, :2] / np.array([pre_scale_x, pre_scale_y])
        return np.concatenate([a, (a @ np.array([0.5, 0.5]) + m[:, 2] - 0.5)[:, None]], axis=1)

    def content_box(self, height: int, width: int) -> tuple[int, int, int, int]:
        """Output pixels whose centre lies inside the box around the mapped source rectangle [0, W) × [0, H)
        (the rectangle itself when there is no rotation)."""
        corners = np.array([[0.0, 0.0], [width, 0.0], [0.0, height], [width, height]])
        m = self.affine()
        mapped = corners @ m[:, :2].T + m[:, 2]
        xs = (mapped[:, 0].min(), mapped[:, 0].max())
        ys = (mapped[:, 1].min(), mapped[:, 1].max())

        def pixel_range(lo, hi, n):
            a = min(max(math.ceil(lo - 0.5), 0), n)
            b = min(max(math.ceil(hi - 0.5), 0), n)
            return a, b

        x1, x2 = pixel_range(*xs, self.out_width)
        y1, y2 = pixel_range(*ys, self.out_height)
        return x1, y1, x2, y2


def letterbox_geometry(height: int, width: int, input_size: tuple[int, int]) -> Geometry:
    """The letterbox of inference (``ops.letterbox``): resized at the top-left, the same rounding."""
    lb = Letterbox.fit(height, width, *input_size)
    return Geometry(lb.scale_x, lb.scale_y, 0.0, 0.0, input_size[0], input_size[1])


def _box_window_iou(boxes: np.ndarray, window: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy, (4,) xyxy -> (N,)"""
    lt = np.maximum(boxes[:, :2], window[:2])
    rb = np.minimum(boxes[:, 2:], window[2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
    area = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1) + np.prod(window[2:] - window[:2]) - inter
    return inter / np.maximum(area, 1e-9)


def random_crop_window(rng: np.random.Generator, boxes: np.ndarray, width: float, height: float, *,
                       min_scale: float = 0.3, max_trials: int = 50) -> tuple[float, float, float, float]:
    """SSD's crop sampler on a width × height canvas: pick a minimum IoU among (no crop, 0.1, 0.3, 0.7, 0.9,
    any), then up to ``max_trials`` windows with sides in [min_scale, 1] of the canvas and aspect ratio in
    [1/2, 2]; accept the first whose best IoU with a box reaches the minimum and that contains a box centre.
    boxes (N, 4) xyxy in canvas coordinates. Returns the window (x0, y0, x1, y1); the whole canvas if none fits.
    """
    full = (0.0, 0.0, float(width), float(height))
    mode = int(rng.integers(6))
    min_iou = (None, 0.1, 0.3, 0.7, 0.9, 0.0)[mode]
    if min_iou is None:
        return full
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2 if len(boxes) else boxes[:, :2]
    for _ in range(max_trials):
        cw = rng.uniform(min_scale * width, width)
        ch = rng.uniform(min_scale * height, height)
        if not 0.5 <= ch / cw <= 2.0:
            continue
        x0 = rng.uniform(0, width - cw)
        y0 = rng.uniform(0, height - ch)
        window = np.array([x0, y0, x0 + cw, y0 + ch])
        if len(boxes) == 0:
            return tuple(window.tolist())
        if _box_window_iou(boxes, window).max() < min_iou:
            continue
        inside = ((centres >= window[:2]) & (centres < window[2:])).all(axis=1)
        if inside.any():
            return tuple(window.tolist())
    return full


def sample_geometry(rng: np.random.Generator, *, height: int, width: int, boxes: np.ndarray,
                    input_size: tuple[int, int], cfg: AugmentConfig) -> Geometry:
    """Random expand -> crop -> mirror -> letterbox -> rotation (probability ``cfg.rotate``, about the centre of
    the crop), composed into one Geometry (source -> network input)."""
    geometry = _sample_axis_aligned(rng, height=height, width=width, boxes=boxes, input_size=input_size, cfg=cfg)
    if cfg.rotate > 0 and cfg.rotate_max_deg > 0:  # no draw otherwise: configurations without it are unchanged
        turn, angle = rng.random(), math.radians(rng.uniform(-cfg.rotate_max_deg, cfg.rotate_max_deg))
        if turn < cfg.rotate:
            x1, y1, x2, y2 = geometry.content_box(height, width)
            geometry = replace(geometry, angle=angle, cx=(x1 + x2) / 2, cy=(y1 + y2) / 2)
    return geometry


def _sample_axis_aligned(rng: np.random.Generator, *, height: int, width: int, boxes: np.ndarray,
                         input_size: tuple[int, int], cfg: AugmentConfig) -> Geometry:
    """expand -> crop -> mirror -> letterbox"""
    # expand: the image sits at (ox, oy) on a canvas `ratio` times its size (SSD zoom-out, probability 1/2)
    ox = oy = 0.0
    canvas_w, canvas_h = float(width), float(height)
    if cfg.expand and cfg.expand_max_ratio > 1 and rng.random() < 0.5:
        ratio = rng.uniform(1.0, cfg.expand_max_ratio)
        canvas_w, canvas_h = width * ratio, height * ratio
        ox = rng.uniform(0, canvas_w - width)
        oy = rng.uniform(0, canvas_h - height)
    x0, y0, x1, y1 = 0.0, 0.0, canvas_w, canvas_h
    if cfg.random_crop:
        shifted = boxes + np.array([ox, oy, ox, oy], dtype=np.float64)
        x0, y0, x1, y1 = random_crop_window(rng, shifted, canvas_w, canvas_h, min_scale=cfg.crop_min_scale)
    mirror = bool(cfg.mirror and rng.random() < 0.5)
    cw, ch = x1 - x0, y1 - y0
    in_h, in_w = input_size
    s = min(in_w / cw, in_h / ch)
    if mirror:  # u = s·(cw - (x + ox - x0))
        return Geometry(-s, s, s * (cw + x0 - ox), s * (oy - y0), in_h, in_w)
    return Geometry(s, s, s * (ox - x0), s * (oy - y0), in_h, in_w)


def _warp_stack(planes_hwc: np.ndarray, matrix: np.ndarray, out_size: tuple[int, int], *, interpolation: int,
                fill) -> np.ndarray:
    """warpAffine of an (H, W, C) array with any C, in chunks OpenCV accepts -> (H_out, W_out, C)."""
    out_h, out_w = out_size
    c = planes_hwc.shape[2]
    chunks = []
    for start in range(0, c, _CV_MAX_CHANNELS):
        part = np.ascontiguousarray(planes_hwc[:, :, start:start + _CV_MAX_CHANNELS])
        warped = cv2.warpAffine(part, matrix, (out_w, out_h), flags=interpolation, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=fill)
        chunks.append(warped.reshape(out_h, out_w, -1))
    return np.concatenate(chunks, axis=2) if len(chunks) > 1 else chunks[0]


def warp_masks(masks: np.ndarray, geometry: Geometry) -> np.ndarray:
    """(N, H, W) bool -> (N, H_out, W_out) bool: bilinear on 0/255 then > 127, i.e. the output pixel centre
    is inside the mask's (bilinearly interpolated) boundary."""
    n = masks.shape[0]
    out_size = (geometry.out_height, geometry.out_width)
    if n == 0:
        return np.zeros((0, *out_size), dtype=bool)
    stack = np.ascontiguousarray(masks.transpose(1, 2, 0)).astype(np.uint8) * 255  # (N, H, W) -> (H, W, N)
    warped = _warp_stack(stack, geometry.opencv_matrix(), out_size, interpolation=cv2.INTER_LINEAR, fill=0)
    return np.ascontiguousarray((warped > 127).transpose(2, 0, 1))


def warp_image(image: np.ndarray, geometry: Geometry, *, fill=(0, 0, 0)) -> np.ndarray:
    """(H, W, 3) uint8 -> (H_out, W_out, 3) uint8, bilinear; shrinking by more than 1/0.75 first averages areas."""
    h, w = image.shape[:2]
    pre_x = pre_y = 1.0
    if min(abs(geometry.sx), abs(geometry.sy)) < _PRESHRINK_BELOW:
        new_w = max(1, int(round(w * abs(geometry.sx))))
        new_h = max(1, int(round(h * abs(geometry.sy))))
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
        pre_x, pre_y = new_w / w, new_h / h
    return cv2.warpAffine(image, geometry.opencv_matrix(pre_x, pre_y), (geometry.out_width, geometry.out_height),
                          flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=tuple(int(v) for v in fill))


def warp_sample(sample: PlaneSample, geometry: Geometry, *, fill=(0, 0, 0), min_instance_area_px: int = 1,
                image: Optional[np.ndarray] = None) -> PlaneSample:
    """Apply ``geometry`` to everything in ``sample`` (the ignore mask is warped as the plane masks are); planes
    left with fewer than ``min_instance_area_px`` mask pixels are dropped, boxes are the tight boxes of the warped
    masks, a mirror negates the normals' x, a rotation turns the normals' (x, y) by the same R(angle) (the
    rotation is taken as one about the principal point: exact for the normal, whose direction a shift of the
    image does not change).
    ``image``: an already warped image to use instead (the letterbox of inference)."""
    h, w = sample.image.shape[:2]
    out_image = warp_image(sample.image, geometry, fill=fill) if image is None else image
    masks = warp_masks(sample.masks, geometry)
    depth = None
    if sample.depth is not None:
        # nearest: depth must not be averaged across plane boundaries; 0 (missing) outside the image
        depth = cv2.warpAffine(sample.depth.astype(np.float32), geometry.opencv_matrix(),
                               (geometry.out_width, geometry.out_height), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    planes = sample.planes.astype(np.float32, copy=True)
    if geometry.mirrored:
        # mirroring the image is mirroring the camera's x axis: n·X + d = 0 holds with nx -> -nx
        planes[:, 0] = -planes[:, 0]
    if geometry.angle:
        # rolling the camera: X' = Rz X, so n' = Rz n, d unchanged
        planes[:, :2] = (planes[:, :2].astype(np.float64) @ geometry.rotation.T).astype(np.float32)
    keep = masks.sum(axis=(1, 2)) >= max(1, min_instance_area_px)
    masks = masks[keep]
    ignore, mask_ignore = (None if m is None else warp_masks(m[None], geometry)[0]
                           for m in (sample.ignore, sample.mask_ignore))
    return PlaneSample(image=out_image, masks=masks, boxes=tight_boxes(masks), labels=sample.labels[keep],
                       planes=planes[keep], depth=depth, content=geometry.content_box(h, w),
                       image_id=sample.image_id, file_name=sample.file_name, ignore=ignore,
                       mask_ignore=mask_ignore)


# ---------------------------------------------------------------------------------------------- photometric
def photometric_distort(image: np.ndarray, rng: np.random.Generator, *, brightness_delta: float = 32.0,
                        contrast_range=(0.5, 1.5), saturation_range=(0.5, 1.5), hue_delta_deg: float = 18.0
                        ) -> np.ndarray:
    """SSD's photometric distortion: each of brightness, contrast (before or after the colour changes),
    saturation and hue with probability 1/2. (H, W, 3) uint8 or float RGB -> (H, W, 3) float32 in [0, 255]."""
    # every random number is drawn whatever is applied, so the stream (and the other augmentations) stay aligned
    do = rng.random(4) < 0.5
    contrast_first = rng.random() < 0.5
    delta = rng.uniform(-brightness_delta, brightness_delta)
    contrast = rng.uniform(*contrast_range)
    saturation = rng.uniform(*saturation_range)
    hue = rng.uniform(-hue_delta_deg, hue_delta_deg)
    img = image.astype(np.float32, copy=True)
    if do[0]:
        img += delta
    if do[1] and contrast_first:
        img *= contrast
    if do[2] or do[3]:
        hsv = cv2.cvtColor(np.clip(img, 0, 255) / 255.0, cv2.COLOR_RGB2HSV)  # float: H in [0, 360), S, V in [0, 1]
        if do[2]:
            hsv[..., 1] = np.clip(hsv[..., 1] * saturation, 0, 1)
        if do[3]:
            hsv[..., 0] = np.mod(hsv[..., 0] + hue, 360.0)
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
    if do[1] and not contrast_first:
        img *= contrast
    return np.clip(img, 0, 255)


def motion_blur_kernel(length_px: int, angle_rad: float) -> np.ndarray:
    """A normalised line of ``length_px`` pixels through the centre of a (L, L) kernel, L = length_px | 1."""
    size = length_px | 1  # odd, so the line is centred
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    dx, dy = math.cos(angle_rad) * (length_px - 1) / 2, math.sin(angle_rad) * (length_px - 1) / 2
    # 8x sub-pixel precision, anti-aliased: the streak keeps its length at every angle
    shift = 3
    p0 = (int(round((c - dx) * 8)), int(round((c - dy) * 8)))
    p1 = (int(round((c + dx) * 8)), int(round((c + dy) * 8)))
    cv2.line(kernel, p0, p1, 1.0, thickness=1, lineType=cv2.LINE_AA, shift=shift)
    total = kernel.sum()
    if total <= 0:
        kernel[c, c] = 1.0
        total = 1.0
    return kernel / total


def motion_blur(image: np.ndarray, rng: np.random.Generator, *, max_length_px: int = 9) -> np.ndarray:
    """Linear motion blur (camera shake, the paper's SLAM-robustness augmentation): a streak of 3..max_length_px
    pixels at a random angle. (H, W, 3) float32 -> (H, W, 3) float32."""
    length = int(rng.integers(3, max(3, max_length_px) + 1))
    angle = rng.uniform(0, math.pi)
    return cv2.filter2D(image.astype(np.float32), -1, motion_blur_kernel(length, angle),
                        borderType=cv2.BORDER_REFLECT)


def gaussian_noise(image: np.ndarray, rng: np.random.Generator, *, max_std: float = 8.0) -> np.ndarray:
    """Additive sensor noise with σ uniform in [0, max_std] grey levels. (H, W, 3) float32 -> clipped float32."""
    sigma = rng.uniform(0.0, max_std)
    noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(image.astype(np.float32) + noise, 0, 255)


# ---------------------------------------------------------------------------------------------- pipelines
def letterbox_sample(sample: PlaneSample, *, input_size: tuple[int, int], min_instance_area_px: int = 1
                     ) -> PlaneSample:
    """No augmentation: the network input exactly as inference letterboxes it (``ops.letterbox``), with the
    masks, boxes and depth mapped alike."""
    h, w = sample.image.shape[:2]
    image, _ = letterbox_image(sample.image, *input_size)
    return warp_sample(sample, letterbox_geometry(h, w, input_size), image=image,
                       min_instance_area_px=min_instance_area_px)


def augment_sample(sample: PlaneSample, rng: np.random.Generator, *, cfg: AugmentConfig,
                   input_size: tuple[int, int], fill=(124, 116, 104), min_instance_area_px: int = 1) -> PlaneSample:
    """Training augmentation: random geometry (expand, crop, mirror; see ``sample_geometry``) to the network input,
    then photometric distortion, motion blur (probability ``cfg.motion_blur``) and Gaussian noise (probability
    ``cfg.gaussian_noise``). ``fill``: colour of the expanded area (the mean: it normalises to ~0, like padding).
    Returns a PlaneSample at ``input_size`` (H, W)."""
    h, w = sample.image.shape[:2]
    geometry = sample_geometry(rng, height=h, width=w, boxes=sample.boxes.astype(np.float64),
                               input_size=input_size, cfg=cfg)
    out = warp_sample(sample, geometry, fill=fill, min_instance_area_px=min_instance_area_px)
    # the draws happen whether or not a step is enabled, so switching one off leaves the others' randomness alone
    blur, noise = rng.random(2)
    photo_rng, blur_rng, noise_rng = rng.spawn(3)
    image = out.image
    if cfg.photometric:
        image = photometric_distort(image, photo_rng)
    if blur < cfg.motion_blur:
        image = motion_blur(image, blur_rng, max_length_px=cfg.motion_blur_max_px)
    if noise < cfg.gaussian_noise:
        image = gaussian_noise(image, noise_rng, max_std=cfg.noise_max_std)
    if image is not out.image:
        image = np.clip(image + 0.5, 0, 255).astype(np.uint8)
    return replace(out, image=image)
