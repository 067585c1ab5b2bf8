"""``SuperPoint``, ``DISK`` and ``ALIKED``: the official extractors' interface on the
crate's GPU extractors. ``extract(image, resize=1024)`` gives the official feature dict, batched:
``keypoints [1, K, 2]`` in the original image's pixels, ``keypoint_scores [1, K]``,
``descriptors [1, K, D]``, ``image_size [1, 2]`` (width, height), all float32."""

import os
from typing import Any, Dict, Optional

import numpy as np

from . import _lightglue_wgpu as _native
from ._conf import Module, merge, require
from ._image import to_rgb8

#: The official ``ImagePreprocessor`` options; only their defaults are this package's.
_PREPROCESS = {"resize": None, "side": "long", "interpolation": "bilinear",
               "align_corners": None, "antialias": True, "grayscale": False}


class Extractor(Module):
    """What the extractors share: ``extract`` (resize, then features) and ``forward``."""

    default_conf: Dict[str, Any] = {}
    preprocess_conf: Dict[str, Any] = {"resize": 1024}
    #: The crate's name of the network.
    kind: str = ""

    def __init__(self, **conf: Any) -> None:
        self.conf = merge(type(self).__name__, self.default_conf, conf, {"weights_dir": None})
        self._check(self.conf)
        d = self.conf.weights_dir
        self._native = _native.Extractor(self._kind(), weights_dir=None if d is None else os.fspath(d))

    def _kind(self) -> str:
        return self.kind

    def _check(self, conf: Any) -> None:
        """``ValueError`` for options this package does not run."""

    def _options(self) -> Dict[str, Any]:
        """``max_keypoints``, ``detection_threshold`` and ``nms`` of the native call."""
        raise NotImplementedError

    def extract(self, img: Any, **conf: Any) -> Dict[str, np.ndarray]:
        """Features of ``img`` (float ``[3, H, W]`` or ``[1, 3, H, W]`` in [0, 1], as
        ``load_image`` gives; grey ``[1, H, W]``; or uint8 ``[H, W, 3]``), its long side
        resized to ``resize`` first (kornia's antialiased bilinear resize, as the official
        ``ImagePreprocessor``; ``None`` keeps the size); keypoints come back in ``img``'s
        pixels."""
        pre = merge("extract", _PREPROCESS, {**self.preprocess_conf, **conf}, {})
        for key in ("side", "interpolation", "align_corners", "antialias"):
            require("extract", key, getattr(pre, key), [_PREPROCESS[key]], "the official default is what runs")
        resize = pre.resize
        if resize is not None and (not isinstance(resize, (int, np.integer)) or isinstance(resize, bool)):
            raise ValueError(f"extract: resize must be an int (the long side) or None, got {resize!r}")
        k, s, d, (w, h) = self._native.extract(
            to_rgb8(img), resize=None if resize is None else int(resize), **self._options()
        )
        return {
            "keypoints": k[None],
            "keypoint_scores": s[None],
            "descriptors": d[None],
            "image_size": np.array([[w, h]], np.float32),
        }

    def __call__(self, data: Dict[str, Any]) -> Dict[str, np.ndarray]:
        return self.forward(data)

    def forward(self, data: Dict[str, Any]) -> Dict[str, np.ndarray]:
        """The official ``forward``: features of ``data["image"]`` (``[1, 3, H, W]``) at its
        size, without ``image_size``."""
        if "image" not in data:
            raise ValueError("Missing key image in data")
        out = self.extract(data["image"], resize=None)
        del out["image_size"]
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.conf!r})"


class DISK(Extractor):
    """DISK (Tyszkiewicz, Fua, Trulls, NeurIPS 2020), the "depth" weights, as
    ``lightglue.DISK``: ``max_num_keypoints`` (``None``: every maximum),
    ``detection_threshold`` (on the heatmap logits), ``nms_window_size``."""

    default_conf = {
        "weights": "depth",
        "max_num_keypoints": None,
        "desc_dim": 128,
        "nms_window_size": 5,
        "detection_threshold": 0.0,
        "pad_if_not_divisible": True,
    }
    preprocess_conf = {"resize": 1024, "grayscale": False}
    kind = "disk"

    def _check(self, c: Any) -> None:
        require("DISK", "weights", c.weights, ["depth"], "the released weights it runs")
        require("DISK", "desc_dim", c.desc_dim, [128], "the released model's width")
        require("DISK", "pad_if_not_divisible", c.pad_if_not_divisible, [True], "it pads")

    def _options(self) -> Dict[str, Any]:
        c = self.conf
        return {
            "max_keypoints": None if c.max_num_keypoints is None else int(c.max_num_keypoints),
            "detection_threshold": float(c.detection_threshold),
            "nms": int(c.nms_window_size),
        }


class ALIKED(Extractor):
    """ALIKED (Zhao, Wu, Xu, Pan, Shen, TIM 2023) as ``lightglue.ALIKED``: ``model_name``
    (``"aliked-n16"``, ``"aliked-n16rot"``, ``"aliked-n32"``, ``"aliked-t16"``),
    ``max_num_keypoints`` (``-1``: the official limit, 20,000), ``detection_threshold``
    (must be positive: the official threshold mode), ``nms_radius``."""

    default_conf = {
        "model_name": "aliked-n16",
        "max_num_keypoints": -1,
        "detection_threshold": 0.2,
        "nms_radius": 2,
    }
    preprocess_conf = {"resize": 1024}

    def _kind(self) -> str:
        return str(self.conf.model_name)

    def _options(self) -> Dict[str, Any]:
        c = self.conf
        n: Optional[int] = None if c.max_num_keypoints is None or c.max_num_keypoints <= 0 else int(c.max_num_keypoints)
        return {
            "max_keypoints": n,
            "detection_threshold": float(c.detection_threshold),
            "nms": int(c.nms_radius),
        }


class SuperPoint(Extractor):
    """SuperPoint (DeTone, Malisiewicz, Rabinovich, CVPRW 2018), Magic Leap's weights, as
    ``lightglue.SuperPoint``: ``max_num_keypoints`` (``None``: every detection),
    ``detection_threshold`` (on the softmax probabilities), ``nms_radius``; gray input as the
    official code converts it (``rgb_to_grayscale``). ``remove_borders`` must stay at least
    ``nms_radius`` (the default, 4, is the official one)."""

    default_conf = {
        "descriptor_dim": 256,
        "nms_radius": 4,
        "max_num_keypoints": None,
        "detection_threshold": 0.0005,
        "remove_borders": 4,
    }
    preprocess_conf = {"resize": 1024}
    kind = "superpoint"

    def _check(self, c: Any) -> None:
        require("SuperPoint", "descriptor_dim", c.descriptor_dim, [256], "the released model's width")
        require("SuperPoint", "remove_borders", c.remove_borders, [4], "the border it runs")
        if c.max_num_keypoints is not None and c.max_num_keypoints <= 0:
            raise ValueError("max_num_keypoints must be positive or None")

    def _options(self) -> Dict[str, Any]:
        c = self.conf
        return {
            "max_keypoints": None if c.max_num_keypoints is None else int(c.max_num_keypoints),
            "detection_threshold": float(c.detection_threshold),
            "nms": int(c.nms_radius),
        }
