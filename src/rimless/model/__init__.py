"""Symbolic mechanics of the walkers (Section 2): energies -> M(q), h(q, dq), B; impact map."""

from rimless.model.mechanics import WalkerModel, build_model

MODELS = ("rimless-torso", "rimless")

__all__ = ["MODELS", "WalkerModel", "build_model"]
