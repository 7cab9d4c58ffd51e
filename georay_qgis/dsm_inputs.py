"""Which project layer an algorithm's DSM input is: the default, and what is refused.

A GeoRay run leaves several rasters in the project: the DSM, its σ, an error raster, and the
DSM's hidden hillshade twin (the same file, custom property ``georay/role`` = hillshade). QGIS
3.22's layer pickers list them all, hidden twins included (the algorithm dialog's GeoRay pickers
leave the twins out: :mod:`georay_qgis.pickers`; a value set otherwise can still be one), so:

- a DSM input defaults to the newest GeoRay DSM in the project (tag ``GEORAY_PRODUCT`` = DSM;
  newest = the most recently written file), not to the first raster;
- a hillshade twin picked as a DSM stands for its DSM (``georay/twin_of``): the same file, so
  picking it is harmless;
- a σ, next-view or error raster given as a DSM is refused, naming the layer and what it is.
"""

import os

from qgis.core import QgsProcessingException, QgsRasterLayer

from .styles import TWIN_PROPERTY, georay_product

WHAT = {"SIGMA": "a GeoRay σ raster (height uncertainty, not heights)",
        "NEXT_VIEW_GAIN": "a GeoRay 'would another view help?' raster (σ reduction, not heights)",
        "ERROR": "a GeoRay error raster (DSM − reference, not heights)"}


def _written_at(layer):
    try:
        return os.path.getmtime(layer.source().split("|")[0])
    except OSError:
        return 0.0


def latest_dsm(project, uncorrected=False):
    """The newest GeoRay DSM layer of ``project`` (None when there is none).

    Args:
        project: a QgsProject (None → None).
        uncorrected: prefer DSMs that no control points corrected yet (Apply Control's input);
            falls back to any DSM.
    """
    if project is None:
        return None
    dsms = [layer for layer in project.mapLayers().values()
            if isinstance(layer, QgsRasterLayer) and georay_product(layer) == "DSM"]
    if uncorrected:
        from .styles import raster_tags

        fresh = [layer for layer in dsms if str(raster_tags(layer).get("GEORAY_CONTROL_POINTS", "0")) in ("", "0")]
        dsms = fresh or dsms
    return max(dsms, key=_written_at) if dsms else None


def latest_dsm_id(project, uncorrected=False):
    """The layer id of :func:`latest_dsm` (a parameter default), or None."""
    layer = latest_dsm(project, uncorrected)
    return layer.id() if layer is not None else None


def dsm_input(layer, project, role="DSM"):
    """The DSM layer an algorithm should read for the layer the user gave as its ``role``.

    A hillshade twin becomes its DSM; a GeoRay σ or error raster raises a QgsProcessingException
    that names the layer and what it is; any other raster (GeoRay DSM or not) is used as given.
    """
    if layer is None:
        return None
    product = georay_product(layer)
    if product == "HILLSHADE":
        dsm = project.mapLayer(layer.customProperty(TWIN_PROPERTY)) if project is not None else None
        return dsm if dsm is not None else layer  # the same file either way
    if product in WHAT:
        newest = latest_dsm(project)
        hint = f" Pick a DSM, e.g. '{newest.name()}'." if newest is not None else " Pick a DSM."
        raise QgsProcessingException(f"{role}: '{layer.name()}' is {WHAT[product]}.{hint}")
    return layer


def sigma_input(layer, project):
    """Score's σ input: refused when it is a GeoRay DSM, error, hillshade or next-view gain (none is σ)."""
    if layer is None:
        return None
    product = georay_product(layer)
    what = {"DSM": "a GeoRay DSM", "HILLSHADE": "a DSM's hillshade", "ERROR": "a GeoRay error raster",
            "NEXT_VIEW_GAIN": "a GeoRay σ-reduction raster (would another view help?)"}.get(product)
    if what:
        raise QgsProcessingException(f"σ raster: '{layer.name()}' is {what}, not a σ (height uncertainty) raster.")
    return layer
