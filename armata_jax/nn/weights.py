"""Raw ``nn.Dense`` parameters, for code that multiplies chains of them out."""

from __future__ import annotations

from typing import Callable

import jax
from flax import linen as nn


class Weights(nn.Module):
    """The parameters of an ``nn.Dense`` (same names, shapes, initialisers),
    returned raw so that chains of them can be multiplied out."""

    features: int
    use_bias: bool = True
    kernel_init: Callable = nn.initializers.lecun_normal()

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jax.Array, jax.Array | None]:
        kernel = self.param("kernel", self.kernel_init, (in_features, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,)) if self.use_bias else None
        return kernel, bias
