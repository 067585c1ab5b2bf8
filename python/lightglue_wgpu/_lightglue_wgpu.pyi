"""Type stubs of the native module (python/src/): the engines behind the official API."""

from os import PathLike
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "PathLike[str]"]
# (keypoints [N, 2], descriptors [N, D], (width, height), scale_orientation [N, 2] or None)
_Side = Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], Tuple[float, float],
              Optional[npt.NDArray[np.float32]]]

class GpuError(RuntimeError): ...
class WeightsError(RuntimeError): ...

def device() -> Dict[str, str]: ...
def read_rgb(path: _Path, exif: bool = True) -> npt.NDArray[np.uint8]: ...

class Matcher:
    kernels: str
    descriptor_dim: int
    needs_scale_orientation: bool
    n_layers: int
    pruning: bool
    last_match_seconds: float
    def __init__(self, features: str, weights: Optional[_Path] = None,
                 weights_dir: Optional[_Path] = None, n_layers: int = 9,
                 depth_confidence: float = 0.95, width_confidence: float = 0.99,
                 filter_threshold: float = 0.1, kernels: str = "auto",
                 precision: str = "f32") -> None: ...
    def match_pairs(self, pairs: Sequence[Tuple[_Side, _Side]]) -> List[dict]: ...
    def match_one_to_many(self, query: _Side, candidates: Sequence[_Side]) -> List[dict]: ...
    def time_match(self, side0: _Side, side1: _Side, repeats: int) -> List[float]: ...

class Extractor:
    kind: str
    descriptor_dim: int
    def __init__(self, kind: str, weights: Optional[_Path] = None,
                 weights_dir: Optional[_Path] = None) -> None: ...
    def extract(self, rgb: npt.NDArray[np.uint8], max_keypoints: Optional[int] = None,
                resize: Optional[int] = None, detection_threshold: Optional[float] = None,
                nms: Optional[int] = None
                ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32],
                           npt.NDArray[np.float32], Tuple[int, int]]: ...
