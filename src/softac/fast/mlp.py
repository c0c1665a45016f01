"""The fused MLP kernels, defined in :mod:`softac.nets.fused` (the nets run their layers through them, so they
live below both the nets and the fast updates); re-exported here, where the hand-written updates and older code
import them."""

from softac.nets.fused import (ACTIVATIONS, FusedMLP, mlp_backward, mlp_forward,  # noqa: F401
                               native_bf16)

__all__ = ["ACTIVATIONS", "FusedMLP", "mlp_backward", "mlp_forward", "native_bf16"]
