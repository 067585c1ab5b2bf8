"""Inputs as numpy arrays: anything ``numpy.asarray`` takes (a torch tensor on any device
too, detached and copied to the CPU first), of a real number type."""

from typing import Any, Tuple

import numpy as np


def as_array(x: Any, name: str, dtype: "np.typing.DTypeLike" = np.float32) -> np.ndarray:
    """``x`` as a C-contiguous array of ``dtype``; ``TypeError`` for what is not numbers."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # a torch tensor, on whatever device
        x = x.detach().cpu()
    try:
        a = np.asarray(x)
    except Exception as e:  # numpy's own message says what it could not convert
        raise TypeError(f"{name}: not an array ({type(x).__name__}): {e}") from e
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name}: dtype {a.dtype} is not a real number type")
    return np.ascontiguousarray(a, dtype=dtype)


def check_shape(a: np.ndarray, name: str, shape: Tuple[Any, ...]) -> None:
    """``ValueError`` unless ``a`` has ``shape`` (``None``: any length; a str: a symbol
    shown in the message, any length)."""
    ok = a.ndim == len(shape) and all(
        not isinstance(s, int) or s == n for s, n in zip(shape, a.shape)
    )
    if not ok:
        want = ", ".join(str(s) for s in shape)
        raise ValueError(f"{name} must be [{want}], got {list(a.shape)}")
