"""Reconstruct: RPC views → DSM and σ on a UTM grid (``georay reconstruct``).

One job per module: :mod:`.job` (the spec and its defaults), :mod:`.pipeline` (the steps),
:mod:`.plan` (windows), :mod:`.pointing`, :mod:`.estimators`, :mod:`.next_view` (the σ
reduction one more view would bring), :mod:`.worker` (one window), :mod:`.scheduler` (in-process
or Dask), :mod:`.writer` (the GeoTIFFs), :mod:`.matching` and :mod:`.rasterize` (their numerics).
"""

from georay.reconstruct.job import ReconstructJob
from georay.reconstruct.pipeline import reconstruct

__all__ = ["ReconstructJob", "reconstruct"]
