"""Feature transforms applied before a head: fixed ones and ones fitted on the support (the memory) only.

    from fastvg.fewshot.transforms import create_transform
    t = create_transform("power", beta=0.5).fit(support)
    head.fit(t.transform(support), labels); head.predict_proba(t.transform(queries))

- ``identity``: nothing.
- ``power`` (Hu et al. 2021, PT-MAP): x -> sign(x) |x|^beta, elementwise. The
  pooled ReLU6 features of EfficientNet-Lite are non-negative, sparse and
  heavy-tailed; the power makes them closer to Gaussian, which is what a
  nearest-mean classifier assumes. Fits nothing (the function is
  :func:`fastvg.vision.power.power_transform`, also the ``-sqrt`` encoders').
- ``whiten``: subtract the support mean and whiten with the support's total
  covariance shrunk towards a multiple of the identity (``shrinkage``), in the
  span of the support (cost O(n^2 dim)); fitted on the support only, so a query
  never takes part.

Every transform is row-wise once fitted (a query's output does not depend on
the other queries), so each frame is still classified on its own.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from fastvg.vision.power import power_transform


class Transform(Protocol):
    """fit(support) -> self; transform(x) -> x' (same number of rows)."""

    name: str

    def fit(self, support: np.ndarray) -> Transform: ...

    def transform(self, x: np.ndarray) -> np.ndarray: ...


class Identity:
    """No transform."""

    name = "identity"

    def fit(self, support: np.ndarray) -> Identity:
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float32)


class PowerTransform:
    """sign(x) |x|^beta elementwise (beta in (0, 1]: 1 is the identity); fits nothing."""

    name = "power"

    def __init__(self, beta: float = 0.5) -> None:
        power_transform(np.zeros(1, np.float32), beta)  # refuses a beta outside (0, 1]
        self.beta = beta

    def fit(self, support: np.ndarray) -> PowerTransform:
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        return power_transform(x, self.beta)


class ShrunkWhitening:
    """(x - mean) (S + a I)^(-1/2) with S the support covariance; a = shrinkage / (1 - shrinkage) x mean variance.

    Computed from the SVD of the centred support (rank <= n), so a fit is
    O(n^2 dim); directions outside the support's span are scaled by 1/sqrt(a).
    The output is multiplied by sqrt(a) so that those directions keep their size.
    """

    name = "whiten"

    def __init__(self, shrinkage: float = 0.5) -> None:
        if not 0.0 < shrinkage < 1.0:
            raise ValueError(f"shrinkage must be in (0, 1), got {shrinkage}")
        self.shrinkage = shrinkage

    def fit(self, support: np.ndarray) -> ShrunkWhitening:
        x = np.asarray(support, dtype=np.float64)
        self.mean_ = x.mean(axis=0)
        d = x - self.mean_
        n, dim = d.shape
        _, s, vt = np.linalg.svd(d, full_matrices=False)
        var = s**2 / max(n, 1)
        mean_var = float(var.sum()) / dim
        a = max(self.shrinkage / (1.0 - self.shrinkage) * mean_var, 1e-12)
        keep = var > 1e-12 * max(float(var.max(initial=0.0)), 1e-30)
        self.basis_ = vt[keep].astype(np.float32)
        # scale in the span relative to outside it: sqrt(a / (var + a)) (1 outside)
        self.gain_ = (np.sqrt(a / (var[keep] + a)) - 1.0).astype(np.float32)
        self.mean_ = self.mean_.astype(np.float32)
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        d = np.asarray(x, dtype=np.float32) - self.mean_
        return d + ((d @ self.basis_.T) * self.gain_) @ self.basis_


_TRANSFORMS = {"identity": Identity, "power": PowerTransform, "whiten": ShrunkWhitening}


def available_transforms() -> list[str]:
    """Names create_transform accepts."""
    return sorted(_TRANSFORMS)


def create_transform(name: str, **params: float) -> Transform:
    """A new, unfitted transform by name (see the module docstring)."""
    if name not in _TRANSFORMS:
        raise ValueError(f"unknown transform {name!r}; choose one of: {', '.join(available_transforms())}")
    return _TRANSFORMS[name](**params)
