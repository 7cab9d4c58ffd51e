"""GeoRay Processing algorithms, one per file, each named after its id."""


def all_algorithms():
    """A fresh instance of every GeoRay algorithm."""
    return []
