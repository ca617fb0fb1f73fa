"""The layer sequence the server computes for each network family.

Convolutional policies (teacher export, Student1, Student2): extractor, trunk, then the
action head (the paper's 3-layer network) or, without one, the action mean layer; the client
clips the decrypted action to [-1, 1] as the library does. The FHE-aware student is one
leveled network already, its leaf layers in order.
"""

from __future__ import annotations

from torch import nn

from ciphernav.export.to_program import leaf_layers
from ciphernav.models.student import ConvPolicyNet


def server_layers(net: nn.Module, head: nn.Module | None = None) -> list[nn.Module]:
    """Leaf layers of `net` (and `head`) in the order the encrypted server applies them."""
    if isinstance(net, ConvPolicyNet):
        tail = leaf_layers(head) if head is not None else [net.action_net]
        return leaf_layers(net.extractor) + leaf_layers(net.trunk) + tail
    if head is not None:
        raise ValueError(f"{type(net).__name__} computes its action itself; it takes no head")
    return leaf_layers(net)
