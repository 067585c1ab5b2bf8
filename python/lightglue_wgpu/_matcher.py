"""``LightGlue``: the official matcher's interface on the crate's GPU matcher.

Feature dicts in, the official result dict out: the same keys, shapes, dtypes and batch
axis as ``lightglue.LightGlue`` returns on the CPU (where it always prunes)."""

import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import _lightglue_wgpu as _native
from ._arrays import as_array, check_shape
from ._conf import Module, merge, require

Features = Dict[str, Any]
Result = Dict[str, Any]

#: Options of this package beyond the official configuration, and their defaults.
EXTRA_OPTIONS = {"weights_dir": None, "kernels": "auto", "precision": "f32"}


class LightGlue(Module):
    """LightGlue (Lindenberger, Sarlin, Pollefeys, ICCV 2023) on the package's GPU.

    ``features``: ``"superpoint"`` (the official default), ``"disk"``, ``"aliked"``,
    ``"sift"`` or ``"doghardnet"`` (the released matchers; the last two take ``scales`` and
    ``oris``); ``weights=`` a converted safetensors file (``lightglue weights convert``)
    is used instead when given. The official
    options keep their meaning (``depth_confidence``, ``width_confidence``,
    ``filter_threshold``, ``n_layers``); ``flash`` and ``mp`` are accepted and change
    nothing. Beyond them: ``weights_dir`` (a folder of the cache's files), ``kernels``
    (``"auto"``, ``"tiled"``, ``"per_point"``) and ``precision`` (``"f32"``, ``"f16"``).
    """

    default_conf: Dict[str, Any] = {
        "name": "lightglue",
        "input_dim": 256,
        "descriptor_dim": 256,
        "add_scale_ori": False,
        "n_layers": 9,
        "num_heads": 4,
        "flash": True,
        "mp": False,
        "depth_confidence": 0.95,
        "width_confidence": 0.99,
        "filter_threshold": 0.1,
        "weights": None,
    }

    required_data_keys = ["image0", "image1"]

    def __init__(self, features: Optional[str] = "superpoint", **conf: Any) -> None:
        self.conf = c = merge("LightGlue", self.default_conf, conf, EXTRA_OPTIONS)
        require("LightGlue", "descriptor_dim", c.descriptor_dim, [256], "the released models' width")
        require("LightGlue", "num_heads", c.num_heads, [4], "the released models' heads")
        if features is None and c.weights is None:
            raise ValueError(
                "LightGlue: name the features ('superpoint', 'disk', 'aliked', 'sift' or "
                "'doghardnet') or pass weights="
            )
        self._native = _native.Matcher(
            features or "",
            # A file given is the one used, whatever ``features`` names (the official code
            # would load the features' released file instead).
            weights=None if c.weights is None else os.fspath(c.weights),
            weights_dir=None if c.weights_dir is None else os.fspath(c.weights_dir),
            n_layers=int(c.n_layers),
            depth_confidence=float(c.depth_confidence),
            width_confidence=float(c.width_confidence),
            filter_threshold=float(c.filter_threshold),
            kernels=c.kernels,
            precision=c.precision,
        )
        self.features = features
        self.conf.input_dim = self._native.descriptor_dim
        self.conf.add_scale_ori = self._native.needs_scale_orientation

    @property
    def kernels(self) -> str:
        """The kernel set that runs: ``"tiled"`` (GPUs) or ``"per_point"`` (CPU adapters)."""
        return self._native.kernels

    def __call__(self, data: Dict[str, Features]) -> Result:
        return self.forward(data)

    def forward(self, data: Dict[str, Features]) -> Result:
        """Matches ``data["image0"]`` with ``data["image1"]``: ``keypoints [B, M, 2]``,
        ``descriptors [B, M, D]``, ``image_size [B, 2]`` (width, height) each. Every batch
        element is its own pair (its own exit and pruning); ``stop`` is an int for one pair,
        an int64 array ``[B]`` for more."""
        for key in self.required_data_keys:
            if key not in data:
                raise ValueError(f"LightGlue: data has no {key!r} (keys: {sorted(data)})")
        s0 = self._sides(data["image0"], "image0")
        s1 = self._sides(data["image1"], "image1")
        if len(s0) != len(s1) or not s0:
            raise ValueError(f"LightGlue: batch sizes {len(s0)} (image0) and {len(s1)} (image1); "
                             "they must be equal and positive")
        return self._batched(self._native.match_pairs(list(zip(s0, s1))), s0, s1)

    def match_batch(self, pairs: Sequence[Tuple[Features, Features]]) -> List[Result]:
        """Matches many pairs at once (on GPUs: every layer's dispatches serve all pairs),
        each pair with its own exit and pruning and the result it gets alone; each result
        is what ``matcher({"image0": f0, "image1": f1})`` returns. The features are batched
        ``[1, ...]`` (as ``extract`` returns them) or not (after ``rbd``). Ctrl-C is heard
        between batches."""
        sides = [(self._one(f0, f"pair {i} image0"), self._one(f1, f"pair {i} image1"))
                 for i, (f0, f1) in enumerate(pairs)]
        results = self._native.match_pairs(sides)
        return [self._batched([r], [a], [b]) for r, (a, b) in zip(results, sides)]

    def match_one_to_many(self, query: Features, candidates: Sequence[Features]) -> List[Result]:
        """Matches ``query`` with each of ``candidates`` (localisation against retrieved
        images); each result is what matching the pair alone returns."""
        q = self._one(query, "query")
        cs = [self._one(c, f"candidate {i}") for i, c in enumerate(candidates)]
        results = self._native.match_one_to_many(q, cs)
        return [self._batched([r], [q], [c]) for r, c in zip(results, cs)]

    # -- features in ---------------------------------------------------------------------

    def _sides(self, feats: Features, name: str) -> list:
        k = as_array(_get(feats, "keypoints", name), f"{name} keypoints")
        check_shape(k, f"{name} keypoints", ("B", "M", 2))
        d = as_array(_get(feats, "descriptors", name), f"{name} descriptors")
        check_shape(d, f"{name} descriptors", (k.shape[0], k.shape[1], "D"))
        size = feats.get("image_size")
        if size is not None:
            size = as_array(size, f"{name} image_size")
            if size.ndim == 1:
                size = np.broadcast_to(size, (k.shape[0],) + size.shape)
            check_shape(size, f"{name} image_size", (k.shape[0], 2))
        so = None
        if self.conf.add_scale_ori:
            so = np.stack([as_array(_get(feats, key, name), f"{name} {key}") for key in ("scales", "oris")], -1)
            check_shape(so, f"{name} scales and oris", (k.shape[0], k.shape[1], 2))
        return [
            (k[b], d[b], _size(k[b]) if size is None else (float(size[b, 0]), float(size[b, 1])),
             None if so is None else np.ascontiguousarray(so[b]))
            for b in range(k.shape[0])
        ]

    def _one(self, feats: Features, name: str) -> tuple:
        k = as_array(_get(feats, "keypoints", name), f"{name} keypoints")
        if k.ndim == 3:
            if k.shape[0] != 1:
                raise ValueError(f"{name}: one image's features, got a batch of {k.shape[0]}")
            return self._sides(feats, name)[0]
        unbatched = {key: (v[None] if key in _PER_POINT else v) for key, v in _items(feats)}
        if "image_size" in feats:
            unbatched["image_size"] = as_array(feats["image_size"], f"{name} image_size").reshape(-1)
        return self._sides(unbatched, name)[0]

    # -- results out ---------------------------------------------------------------------

    def _batched(self, results: List[dict], s0: list, s1: list) -> Result:
        n_layers = self._native.n_layers
        for r, a, b in zip(results, s0, s1):
            if len(a[0]) == 0 or len(b[0]) == 0:
                # The official forward breaks out of its first layer: stop 1, each point
                # counted once where it prunes.
                r["stop"] = 1
                r["prune0"] = np.ones_like(r["prune0"])
                r["prune1"] = np.ones_like(r["prune1"])
        out: Result = {}
        for key in ("matches0", "matches1", "matching_scores0", "matching_scores1"):
            out[key] = np.stack([r[key] for r in results])
        empty = any(len(a[0]) == 0 or len(b[0]) == 0 for a, b in zip(s0, s1))
        if empty:
            # The official "no keypoints" return: arrays [B, 0, 2] and [B, 0], not lists.
            out["matches"] = np.zeros((len(results), 0, 2), np.int64)
            out["scores"] = np.zeros((len(results), 0), np.float32)
        else:
            out["matches"] = [r["matches"] for r in results]
            out["scores"] = [r["scores"] for r in results]
        stops = [r["stop"] for r in results]
        out["stop"] = stops[0] if len(stops) == 1 else np.array(stops, np.int64)
        for key in ("prune0", "prune1"):
            p = np.stack([r[key] for r in results])
            # Without pruning the official prune arrays are float, n_layers everywhere.
            out[key] = p if self._native.pruning else np.full(p.shape, n_layers, np.float32)
        return out

    def __repr__(self) -> str:
        return (f"LightGlue(features={self.features!r}, kernels={self.kernels!r}, "
                f"depth_confidence={self.conf.depth_confidence}, "
                f"width_confidence={self.conf.width_confidence}, "
                f"filter_threshold={self.conf.filter_threshold})")


#: Keys of a feature dict with one row per keypoint (given a batch axis in ``_one``).
_PER_POINT = ("keypoints", "descriptors", "keypoint_scores", "scales", "oris")


def _items(feats: Features):
    for key in _PER_POINT:
        if key in feats:
            yield key, as_array(feats[key], key)


def _get(feats: Features, key: str, name: str) -> Any:
    if not isinstance(feats, dict):
        raise TypeError(f"{name}: a feature dict (keypoints, descriptors, image_size), got {type(feats).__name__}")
    if key not in feats:
        raise ValueError(f"{name} has no {key!r} (keys: {sorted(feats)})")
    return feats[key]


def _size(k: np.ndarray) -> Tuple[float, float]:
    """The official size without ``image_size``: 1 + the keypoints' extent per axis."""
    if len(k) == 0:
        return (1.0, 1.0)
    extent = 1.0 + k.max(0) - k.min(0)
    return (float(extent[0]), float(extent[1]))
