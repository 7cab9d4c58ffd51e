"""Acquisition geometry of a set of RPC views: footprints, viewing angles, stereo strength.

These are the numbers a photogrammetrist checks before matching: where each image lies on
the ground, from which direction it was taken, how strongly the views converge, and how many
pixels of parallax one metre of height makes (the disparity rate ρ, seed Eq. disprate).
"""

from __future__ import annotations

import numpy as np

from georay.camera.rpc import RPCModel, disparity_rate


def line_of_sight(zenith_deg, azimuth_deg) -> np.ndarray:
    """Unit vector (east, north, up) from the ground towards the satellite."""
    z = np.radians(zenith_deg)
    a = np.radians(azimuth_deg)
    return np.stack([np.sin(z) * np.sin(a), np.sin(z) * np.cos(a), np.cos(z)], axis=-1)


def convergence_angle_deg(angles_a, angles_b) -> float:
    """Angle between two lines of sight given as (zenith_deg, azimuth_deg) pairs."""
    va = line_of_sight(*angles_a)
    vb = line_of_sight(*angles_b)
    return float(np.degrees(np.arccos(np.clip(np.dot(va, vb), -1.0, 1.0))))


def footprint_overlap(rings) -> float:
    """The share of the smallest footprint that every footprint covers.

    Args:
        rings: footprints, each an [N + 1, 2] (lon, lat) degrees ring (:meth:`RPCModel.footprint`).

    Returns:
        1 when every view sees all of the smallest footprint, 0 when they see no common ground.
        Areas are in square degrees: the ratio of two areas a few tens of km apart is the same.
    """
    from shapely.geometry import Polygon

    polygons = [Polygon(r).buffer(0) for r in rings]
    common = polygons[0]
    for p in polygons[1:]:
        common = common.intersection(p)
    smallest = min(p.area for p in polygons)
    return float(common.area / smallest) if smallest > 0 else 0.0


def view_geometry(models: list[RPCModel], sizes: list[tuple[int, int]], height_m: float,
                  names: list[str] | None = None, reference: int = 0) -> dict:
    """Geometry report of N views at a ground height.

    Args:
        models: RPC camera of each view.
        sizes: (width, height) in pixels of each view.
        height_m: ground height (metres above the ellipsoid) at which footprints, angles and
            rates are evaluated.
        names: labels of the views (file names).
        reference: index of the reference view for disparity rates.

    Returns:
        JSON-ready dict: per view its footprint ring (lon, lat), centre, zenith/azimuth at the
        image centre, ground sample distance; per pair the convergence angle, base-to-height
        ratio, disparity rate at the reference image centre and footprint overlap
        (:func:`footprint_overlap`); ``overlap``: the share of the smallest footprint all views see.
    """
    names = names or [f"view_{i}" for i in range(len(models))]
    views = []
    for name, model, (w, h) in zip(names, models, sizes):
        c, r = w / 2.0, h / 2.0
        zen, az = model.incidence_angles(c, r, height_m)
        lon, lat = model.localize(c, r, height_m)
        # ground sample distance: ground distance between neighbouring pixel centres
        lon1, lat1 = model.localize(np.array([c + 1, c]), np.array([r, r + 1]), np.full(2, height_m))
        from georay.camera.geodesy import lonlat_to_utm, utm_epsg

        epsg = utm_epsg(float(lon), float(lat))
        x0, y0 = lonlat_to_utm(lon, lat, epsg)
        x1, y1 = lonlat_to_utm(lon1, lat1, epsg)
        gsd = np.hypot(x1 - x0, y1 - y0)
        ring = model.footprint(w, h, height_m)
        views.append({
            "name": name, "width_px": int(w), "height_px": int(h),
            "centre_lon_deg": float(lon), "centre_lat_deg": float(lat),
            "zenith_deg": float(zen), "azimuth_deg": float(az),
            "gsd_col_m": float(gsd[0]), "gsd_row_m": float(gsd[1]),
            "footprint_lonlat": ring.tolist(),
            "rpc_height_offset_m": model.h_off, "rpc_height_scale_m": model.h_scale,
        })
    ref = views[reference]
    rc, rr = ref["width_px"] / 2.0, ref["height_px"] / 2.0
    pairs = []
    for j, view in enumerate(views):
        if j == reference:
            continue
        rho, dq = disparity_rate(models[reference], models[j], rc, rr, height_m)
        conv = convergence_angle_deg((ref["zenith_deg"], ref["azimuth_deg"]), (view["zenith_deg"], view["azimuth_deg"]))
        pairs.append({
            "reference": ref["name"], "source": view["name"],
            "convergence_deg": conv,
            "base_to_height": float(2.0 * np.tan(np.radians(conv) / 2.0)),
            "disparity_rate_px_per_m": float(rho),
            "disparity_direction_px_per_m": [float(dq[0]), float(dq[1])],
            "overlap": footprint_overlap([ref["footprint_lonlat"], view["footprint_lonlat"]]),
        })
    return {"height_m": float(height_m), "reference": ref["name"], "views": views, "pairs": pairs,
            "overlap": footprint_overlap([v["footprint_lonlat"] for v in views])}


def footprints_geojson(report: dict) -> dict:
    """The footprints of :func:`view_geometry` as a GeoJSON FeatureCollection (EPSG:4326)."""
    features = []
    for v in report["views"]:
        props = {k: v[k] for k in ("name", "zenith_deg", "azimuth_deg", "gsd_col_m", "gsd_row_m")}
        props["height_m"] = report["height_m"]
        features.append({"type": "Feature", "properties": props,
                         "geometry": {"type": "Polygon", "coordinates": [v["footprint_lonlat"]]}})
    return {"type": "FeatureCollection", "features": features}
