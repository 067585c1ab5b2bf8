"""LightGlue feature matching, with the SuperPoint, DISK and ALIKED extractors, on any
Vulkan, Metal or DX12 GPU (or Mesa's software Vulkan driver), through the official ``lightglue`` API and
without PyTorch::

    from lightglue_wgpu import LightGlue, DISK, load_image, rbd

    extractor = DISK(max_num_keypoints=2048).eval()
    matcher = LightGlue(features="disk").eval()
    feats0 = extractor.extract(load_image("a.jpg"))
    feats1 = extractor.extract(load_image("b.jpg"))
    matches01 = matcher({"image0": feats0, "image1": feats1})
    feats0, feats1, matches01 = [rbd(x) for x in (feats0, feats1, matches01)]

Inputs are numpy arrays or anything ``numpy.asarray`` takes; outputs are numpy arrays. The
GIL is released while the GPU works. Bad input raises ``ValueError`` (or ``TypeError``);
no usable GPU raises ``GpuError``, missing weights ``WeightsError`` (both ``RuntimeError``).
"""

from ._lightglue_wgpu import GpuError, WeightsError, __version__, device
from ._extract import ALIKED, DISK, Extractor, SuperPoint
from ._image import load_image, numpy_image_to_torch, read_image, resize_image
from ._matcher import LightGlue
from ._utils import match_pair, rbd

__all__ = [
    "ALIKED",
    "DISK",
    "Extractor",
    "GpuError",
    "LightGlue",
    "WeightsError",
    "__version__",
    "device",
    "load_image",
    "match_pair",
    "numpy_image_to_torch",
    "rbd",
    "read_image",
    "resize_image",
    "SuperPoint",
]
