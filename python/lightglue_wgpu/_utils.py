"""The official ``lightglue.utils`` helpers that scripts call: ``rbd`` and ``match_pair``."""

from typing import Any, Dict, Tuple

import numpy as np


def _is_tensor(v: Any) -> bool:
    return type(v).__name__ == "Tensor" and type(v).__module__.startswith("torch")


def rbd(data: Dict[str, Any]) -> Dict[str, Any]:
    """Removes the batch axis: the first element of every array (and list); other values,
    such as ``stop`` of one pair, as they are."""
    return {
        k: v[0] if isinstance(v, (np.ndarray, list)) or _is_tensor(v) else v
        for k, v in data.items()
    }


def match_pair(
    extractor: Any, matcher: Any, image0: Any, image1: Any, device: str = "cpu", **preprocess: Any
) -> Tuple[Dict[str, Any], Dict[str, Any], Dict[str, Any]]:
    """Extracts both images' features and matches them; returns ``(feats0, feats1,
    matches01)`` without the batch axis (``device`` is accepted and changes nothing)."""
    feats0 = extractor.extract(image0, **preprocess)
    feats1 = extractor.extract(image1, **preprocess)
    matches01 = matcher({"image0": feats0, "image1": feats1})
    return rbd(feats0), rbd(feats1), rbd(matches01)
