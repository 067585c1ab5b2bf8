"""The official models' configuration dicts: defaults merged with the caller's keys, the
keys this package does not know refused (a misspelt key would otherwise be ignored)."""

from types import SimpleNamespace
from typing import Any, Dict, Iterable


def merge(
    model: str, defaults: Dict[str, Any], conf: Dict[str, Any], extra: Dict[str, Any]
) -> SimpleNamespace:
    """``defaults`` and ``extra`` (this package's options) updated by ``conf``, whose keys
    must be one or the other."""
    unknown = sorted(set(conf) - set(defaults) - set(extra))
    if unknown:
        known = ", ".join(sorted(set(defaults) | set(extra)))
        raise TypeError(f"{model}: unknown option(s) {', '.join(unknown)}; known: {known}")
    return SimpleNamespace(**{**defaults, **extra, **conf})


def require(model: str, name: str, value: Any, allowed: Iterable[Any], why: str) -> None:
    """``ValueError`` unless ``value`` is one of ``allowed`` (``why``: what this package runs)."""
    allowed = list(allowed)
    if value not in allowed:
        raise ValueError(f"{model}: {name}={value!r} is not supported ({why}); use {allowed[0]!r}")


class Module:
    """What code written for ``torch.nn.Module`` calls on a model: ``.eval()``, ``.to()``,
    ``.cuda()``, ``.cpu()``, all of which return the model (the device is the package's own,
    ``lightglue_wgpu.device()``)."""

    def eval(self) -> "Module":
        """Returns the model (it has no training mode)."""
        return self

    def train(self, mode: bool = True) -> "Module":
        """Refused for ``mode=True``: the package runs inference only."""
        if mode:
            raise RuntimeError(f"{type(self).__name__}: this package runs inference only")
        return self

    def to(self, *args: Any, **kwargs: Any) -> "Module":
        """Returns the model: it runs on the package's GPU whatever the device named."""
        return self

    def cuda(self, *args: Any, **kwargs: Any) -> "Module":
        """Returns the model (see ``to``)."""
        return self

    def cpu(self) -> "Module":
        """Returns the model (see ``to``)."""
        return self

    def requires_grad_(self, requires_grad: bool = True) -> "Module":
        """Returns the model (there are no gradients)."""
        return self
