"""The ARMATA network: gated GCN encoders (``encoder``), Networks I-III
(``decoder``) and the module tying them together (``model``)."""

from armata_jax.nn.model import ARMATA, Cache, ModelConfig, init_params, param_count

__all__ = ["ARMATA", "Cache", "ModelConfig", "init_params", "param_count"]
