"""Reconstruct: RPC views → DSM and σ on a UTM grid (``georay reconstruct``)."""

from georay.reconstruct.pipeline import ReconstructJob, reconstruct

__all__ = ["ReconstructJob", "reconstruct"]
