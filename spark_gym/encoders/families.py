"""Per-family adapters over Hugging Face vision towers.

An adapter only says where each piece of the backend's own model lives (embeddings, blocks,
final norm, pooling head) and how they connect; every layer that runs is the backend's module.
``tests/encoders`` checks each adapter against the backend's own forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Family:
    """How one transformers model class maps onto the encoder contract.

    Attributes:
        name: family name (``clip``, ``siglip``, ``dinov2``, ``vit``).
        model_class: the transformers class holding the vision tower.
        config_class: its config class.
        model_types: ``config.model_type`` values this family loads.
        blocks_path: dotted attribute path of the ``nn.ModuleList`` of transformer blocks.
        has_cls: the sequence starts with a CLS token.
        always_interpolates: the embeddings interpolate position encodings without being asked.
    """

    name: str
    model_class: str
    config_class: str
    model_types: tuple[str, ...]
    blocks_path: tuple[str, ...]
    has_cls: bool
    always_interpolates: bool = False

    # -- the pieces of the forward -------------------------------------------------------------
    def embeddings(self, model: nn.Module, pixel_values: torch.Tensor) -> torch.Tensor:
        """Patch embeddings plus position encodings, (B, N, D), without the CLS token."""
        size = pixel_values.shape[-1]
        if self.always_interpolates:
            seq = model.embeddings(pixel_values)
        else:
            interpolate = size != model.config.image_size
            seq = model.embeddings(pixel_values, interpolate_pos_encoding=interpolate)
        return seq[:, 1:] if self.has_cls else seq

    def prefix(self, model: nn.Module) -> torch.Tensor | None:
        """The CLS token with its position encoding, (1, 1, D), or ``None`` for CLS-free towers."""
        emb = model.embeddings
        if self.name == "clip":
            return (emb.class_embedding + emb.position_embedding.weight[0]).view(1, 1, -1)
        if self.has_cls:
            return emb.cls_token + emb.position_embeddings[:, :1]
        return None

    def blocks(self, model: nn.Module) -> nn.ModuleList:
        module: nn.Module = model
        for attr in self.blocks_path:
            module = getattr(module, attr)
        return module  # type: ignore[return-value]

    def pre_blocks(self, model: nn.Module, seq: torch.Tensor) -> torch.Tensor:
        return model.pre_layrnorm(seq) if self.name == "clip" else seq

    def finish(self, model: nn.Module, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(cls (B, D), patches (B, N, D)) from the last block's output, after the final norm."""
        if self.name == "clip":
            normed = model.post_layernorm(hidden)
            return normed[:, 0], normed[:, 1:]
        if self.name == "siglip":
            normed = model.post_layernorm(hidden)
            pooled = model.head(normed) if model.config.vision_use_head else normed.mean(dim=1)
            return pooled, normed
        normed = model.layernorm(hidden)
        return normed[:, 0], normed[:, 1:]

    # -- construction ------------------------------------------------------------------------
    def model_cls(self) -> type[nn.Module]:
        import transformers

        return getattr(transformers, self.model_class)

    def config_cls(self) -> type:
        import transformers

        return getattr(transformers, self.config_class)


FAMILY_TABLE: dict[str, Family] = {
    "clip": Family(
        "clip",
        "CLIPVisionModel",
        "CLIPVisionConfig",
        ("clip", "clip_vision_model"),
        ("encoder", "layers"),
        has_cls=True,
    ),
    "siglip": Family(
        "siglip",
        "SiglipVisionModel",
        "SiglipVisionConfig",
        ("siglip", "siglip_vision_model"),
        ("encoder", "layers"),
        has_cls=False,
    ),
    "dinov2": Family(
        "dinov2",
        "Dinov2Model",
        "Dinov2Config",
        ("dinov2",),
        ("encoder", "layer"),
        has_cls=True,
        always_interpolates=True,
    ),
    "vit": Family("vit", "ViTModel", "ViTConfig", ("vit", "deit"), ("layers",), has_cls=True),
}


def family_for_model_type(model_type: str) -> Family | None:
    """The family that loads checkpoints whose ``config.model_type`` is ``model_type``."""
    for family in FAMILY_TABLE.values():
        if model_type in family.model_types:
            return family
    return None


def family_of_module(module: nn.Module) -> Family | None:
    """The family whose model class ``module`` is an instance of (used to find Theia's backbone)."""
    for family in FAMILY_TABLE.values():
        if isinstance(module, family.model_cls()):
            return family
    return None
