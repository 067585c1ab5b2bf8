"""``lightglue.utils``'s names, so that ``from lightglue.utils import load_image, rbd``
ports by changing the package's name."""

from ._image import load_image, numpy_image_to_torch, read_image, resize_image
from ._utils import match_pair, rbd

__all__ = ["load_image", "match_pair", "numpy_image_to_torch", "rbd", "read_image", "resize_image"]
