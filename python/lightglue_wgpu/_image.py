"""``load_image`` as the official ``lightglue.utils`` reads images: RGB upright by the EXIF
orientation (as ``cv2.imread``), optionally resized as ``cv2.resize(..., INTER_AREA)``
(the official ``resize_image``), then float32 ``[3, H, W]`` in [0, 1]."""

import os
from typing import Any, List, Tuple, Union

import numpy as np

from . import _lightglue_wgpu as _native


def read_image(path: Any, grayscale: bool = False) -> np.ndarray:
    """The image file as uint8 ``[H, W, 3]`` RGB (``[H, W]`` with ``grayscale``), upright;
    ``FileNotFoundError`` when it does not exist, ``ValueError`` when it is not a readable
    JPEG or PNG."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"No image at path {path}.")
    rgb = _native.read_rgb(path)
    if grayscale:
        # OpenCV's RGB to grey weights (cv2.IMREAD_GRAYSCALE decodes to the same luma).
        grey = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    return rgb


def _area_weights(src: int, dst: int) -> np.ndarray:
    """``[dst, src]`` weights of OpenCV's INTER_AREA along one axis: shrinking, each output
    pixel the mean of the source interval it covers; enlarging, OpenCV's variant of linear
    interpolation (``fx = (dx + 1) - (sx + 1) * dst / src``, its fraction where positive)."""
    w = np.zeros((dst, src))
    scale = src / dst
    if scale >= 1.0:
        for i in range(dst):
            lo, hi = i * scale, (i + 1) * scale
            for j in range(int(np.floor(lo)), min(int(np.ceil(hi)), src)):
                w[i, j] = min(hi, j + 1) - max(lo, j)
        return w / scale
    inv = dst / src
    step = 1.0 / inv  # in OpenCV's arithmetic: where a product lands on an integer, its floor
    for i in range(dst):
        j = int(np.floor(i * step))
        f = float(np.float32((i + 1) - (j + 1) * inv))
        f = 0.0 if f <= 0 else f - np.floor(f)
        if j >= src - 1:
            j, f = src - 1, 0.0
        w[i, j] += 1 - f
        if f > 0:
            w[i, j + 1] += f
    return w


def resize_image(
    image: np.ndarray, size: Union[List[int], int], fn: str = "max", interp: str = "area"
) -> Tuple[np.ndarray, Tuple[float, float]]:
    """The official ``resize_image``: an int resizes the long side (``fn="max"``) or the
    short one (``"min"``) to ``size``, a pair is ``(h, w)``; returns the image and the
    scale ``(w_new / w, h_new / h)``. Only ``interp="area"`` (the official default)."""
    if interp != "area":
        raise ValueError(f"resize_image: interp={interp!r}; this package resizes as 'area'")
    h, w = image.shape[:2]
    if isinstance(size, int):
        scale = size / {"max": max, "min": min}[fn](h, w)
        h_new, w_new = int(round(h * scale)), int(round(w * scale))
    elif isinstance(size, (tuple, list)) and len(size) == 2:
        h_new, w_new = (int(v) for v in size)
    else:
        raise ValueError(f"Incorrect new size: {size}")
    if h_new < 1 or w_new < 1:
        raise ValueError(f"resize_image: {w}×{h} to {size} leaves {w_new}×{h_new} pixels")
    wy, wx = _area_weights(h, h_new), _area_weights(w, w_new)
    rows = np.tensordot(wy, image.astype(np.float64), axes=(1, 0))  # [h_new, w, ...]
    out = np.moveaxis(np.tensordot(rows, wx, axes=(1, 1)), -1, 1)  # [h_new, w_new, ...]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8), (w_new / w, h_new / h)


def numpy_image_to_torch(image: np.ndarray) -> np.ndarray:
    """The official conversion, to numpy: ``[H, W, C]`` to ``[C, H, W]`` (``[H, W]`` to
    ``[1, H, W]``), divided by 255 in float64, as float32."""
    if image.ndim == 3:
        image = image.transpose((2, 0, 1))
    elif image.ndim == 2:
        image = image[None]
    else:
        raise ValueError(f"Not an image: {image.shape}")
    return np.ascontiguousarray(image / 255.0, dtype=np.float32)


def load_image(path: Any, resize: Union[int, List[int], None] = None, **kwargs: Any) -> np.ndarray:
    """The official ``load_image``: float32 ``[3, H, W]`` in [0, 1], upright by the EXIF
    orientation, its long side resized to ``resize`` when given (``kwargs`` as
    ``resize_image``'s)."""
    image = read_image(path)
    if resize is not None:
        image, _ = resize_image(image, resize, **kwargs)
    return numpy_image_to_torch(image)


def to_rgb8(image: Any) -> np.ndarray:
    """An image as the extractors take it, uint8 ``[H, W, 3]``: from a float ``[3, H, W]``
    or ``[1, 3, H, W]`` in [0, 1] (grey ``[1, H, W]`` expanded, as the official extractors
    do), rounded to 1/255 steps (what ``load_image`` gives is exact); a uint8 ``[H, W, 3]``
    array is taken as it is."""
    from ._arrays import as_array

    if isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        return np.ascontiguousarray(image)
    a = as_array(image, "image")
    if a.ndim == 4:
        if a.shape[0] != 1:
            raise ValueError(f"image: one image at a time, got a batch of {a.shape[0]}")
        a = a[0]
    if a.ndim != 3 or a.shape[0] not in (1, 3):
        raise ValueError(f"image must be [3, H, W] (or [1, 3, H, W], or grey [1, H, W]), got {list(a.shape)}")
    if not np.isfinite(a).all():
        raise ValueError("image: has NaN or infinite values")
    lo, hi = float(a.min(initial=0.0)), float(a.max(initial=0.0))
    if lo < 0.0 or hi > 1.0:
        raise ValueError(f"image: values must be in [0, 1], got [{lo}, {hi}]")
    if a.shape[0] == 1:
        a = np.repeat(a, 3, axis=0)
    return np.ascontiguousarray(np.rint(a.transpose(1, 2, 0) * 255.0).astype(np.uint8))
