"""GeoRay backend: RPC geometry, synthetic scenes, the GeoRay network, scoring and control.

Heavy dependencies (torch) are imported by the modules that need them, never here, so that
``georay --help`` and the geometry tools start instantly.
"""

__version__ = "0.1.0"
