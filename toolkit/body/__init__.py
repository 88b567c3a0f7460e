"""SMPL-format body models: loading, skinning, derivatives, part segmentation."""

from toolkit.body.model import BodyModel, load_model

__all__ = ["BodyModel", "load_model"]
