"""The skinned 20-joint body model built from the MakeHuman assets (paper Sect. 2)."""

from depthpose.body.model import ACTOR_MESHES, MESHES, BodyModel, build_body_model, load_body_model

__all__ = ["ACTOR_MESHES", "MESHES", "BodyModel", "build_body_model", "load_body_model"]
