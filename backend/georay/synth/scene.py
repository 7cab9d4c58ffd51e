"""Make one SatGauge-synth tile: plan, build the truth scene, render, fit RPCs, write.

Output folder (the contract other parts of GeoRay rely on):

- ``view_<i>.tif``: uint16 images without a geotransform, with the *delivered* RPC in the
  GeoTIFF RPC tags: it carries the pointing bias and sees heights in the RPC frame
  (h_rpc = h_truth + datum offset).
- ``truth_dsm.tif``: float32 truth DSM, UTM zone of the scene centre, north-up, nodata −9999,
  metres above the WGS84 ellipsoid in the truth frame.
- ``truth_view_<i>.tif``: float32, the size of view i, no CRS: truth-frame height of the first
  surface hit by each pixel centre's line of sight (−9999 where undefined).
- ``scene.json``: everything true about the tile (angles, biases, datum offset, the unbiased
  RPCs in the RPC frame, fit errors, radiometry, the rigorous sensor). Inference never reads it.

The same (tier, seed, size, views, options) always gives the same bytes. Seeds below 9000 are
for training and tuning, 9000 and up are held out for evaluation.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from georay.camera.geodesy import lonlat_to_utm, utm_epsg, utm_to_lonlat
from georay.camera.rpc import ImageBias, RPCModel, disparity_rate
from georay.errors import BadInput
from georay.grid import Grid
from georay.io import NODATA, write_geotiff
from georay.synth._threads import single_threaded_blas
from georay.synth.raycast import HeightField
from georay.synth.render import (
    Radiometry,
    ShadingMaps,
    draw_radiometry,
    fine_texture,
    render_view,
    sky_openness,
    sun_vector,
    sun_visibility,
    surface_normals,
)
from georay.synth.rpcfit import MAX_FIT_ERROR_PX, fit_rpc
from georay.synth.sensor import PushbroomCamera, convergence_deg, geodetic_to_ecef
from georay.synth.terrain import CLASS_NAMES, generate_surface
from georay.synth.tiers import HELD_OUT_SEED, TIERS, Region, Tier, check_seed, get_tier
from georay.synth.tile_writers import write_json, write_truth_view, write_view
from georay.synth.viewing import plan_views

FORMAT = "georay-synth/1"
SCENE_FILE = "scene.json"

#: Height band (m) around the base height that the terrain of each style stays within.
_RELIEF_BOUND_M = {"periurban": 80.0, "arid": 100.0, "city": 20.0}
#: Extra ground (m) around the union of the view footprints.
_MARGIN_M = 12.0


def _progress(progress, fraction: float, stage: str) -> None:
    if progress is not None:
        progress.progress(fraction, stage)


def check_inputs(tier, seed, size_px, n_views, bias_px=None, datum_offset_m=None):
    """Validated (Tier, seed, size, views); :class:`BadInput` naming the option otherwise."""
    tier = get_tier(tier)
    seed = check_seed(seed)
    if isinstance(size_px, bool) or not isinstance(size_px, (int, np.integer)) or not 32 <= int(size_px) <= 8192:
        raise BadInput(f"--size {size_px!r} must be an integer number of pixels from 32 to 8192")
    if isinstance(n_views, bool) or not isinstance(n_views, (int, np.integer)) or not 2 <= int(n_views) <= 12:
        raise BadInput(f"--views {n_views!r} must be an integer from 2 to 12")
    if bias_px is not None and not (np.isfinite(bias_px) and 0 <= bias_px <= 100):
        raise BadInput(f"--bias-px {bias_px!r} must be a number of pixels from 0 to 100")
    if datum_offset_m is not None and not (np.isfinite(datum_offset_m) and abs(datum_offset_m) <= 1000):
        raise BadInput(f"--datum-offset-m {datum_offset_m!r} must be a number of metres within ±1000")
    return tier, seed, int(size_px), int(n_views)


def _prepare_out_dir(out_dir) -> Path:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    if not out.is_dir() or not os.access(out, os.W_OK | os.X_OK):
        raise BadInput(f"--out {out}: the folder is not writable; choose another one")
    return out


def _rngs(tier: Tier, seed: int) -> dict[str, np.random.Generator]:
    """Independent generators per component, so that one component's draws never shift another's."""
    tier_index = list(TIERS).index(tier.name)
    names = ("place", "views", "surface", "radiometry", "bias", "noise", "texture")
    children = np.random.SeedSequence([seed, tier_index, 3]).spawn(len(names))
    return {n: np.random.default_rng(c) for n, c in zip(names, children)}


def _draw_bias(rng, magnitude_px: float, centre) -> ImageBias:
    """Constant offset of about ``magnitude_px`` in a random direction plus a small linear drift
    (about a tenth of it at the image edge)."""
    if magnitude_px == 0:
        return ImageBias(centre=tuple(centre))
    ang = rng.uniform(0, 2 * np.pi)
    m = magnitude_px * rng.uniform(0.7, 1.3)
    A = rng.normal(0.0, 0.1 * magnitude_px / max(centre), (2, 2))
    return ImageBias(float(m * np.cos(ang)), float(m * np.sin(ang)), tuple(map(tuple, A.tolist())), tuple(centre))


def _grid_for(plans, epsg: int, cx: float, cy: float, cell: float, h_band) -> Grid:
    """The UTM grid covering every view's footprint at both ends of the height band, plus a margin."""
    xs, ys = [], []
    for p in plans:
        cam = p.camera
        t = np.linspace(0, 1, 9)
        cols = np.concatenate([t * cam.width, np.full(9, cam.width), t * cam.width, np.zeros(9)])
        rows = np.concatenate([np.zeros(9), t * cam.height, np.full(9, cam.height), t * cam.height])
        for h in h_band:
            lon, lat = cam.localize(cols, rows, np.full(cols.shape, h))
            x, y = lonlat_to_utm(lon, lat, epsg)
            xs.append(x)
            ys.append(y)
    xs, ys = np.concatenate(xs), np.concatenate(ys)
    half_x = max(cx - xs.min(), xs.max() - cx) + _MARGIN_M
    half_y = max(cy - ys.min(), ys.max() - cy) + _MARGIN_M
    nx, ny = 2 * int(np.ceil(half_x / cell)), 2 * int(np.ceil(half_y / cell))
    return Grid.north_up(epsg, cx - nx / 2 * cell, cy + ny / 2 * cell, cell, nx, ny)


def _grid_azimuth(lon: float, lat: float, epsg: int, azimuth_deg: float) -> float:
    """A true azimuth (deg) as an azimuth from UTM grid north (removes meridian convergence)."""
    x0, y0 = lonlat_to_utm(lon, lat, epsg)
    x1, y1 = lonlat_to_utm(lon, lat + 1e-3, epsg)
    convergence = np.degrees(np.arctan2(float(x1 - x0), float(y1 - y0)))
    return float((azimuth_deg - convergence) % 360.0)


def make_scene(tier: str, seed: int, size_px: int, n_views: int, out_dir, bias_px: float | None = None,
               datum_offset_m: float | None = None, progress=None, markers=None) -> dict:
    """Make one synthetic tile and write it to ``out_dir``.

    Args:
        tier: ``L1``, ``L2`` or ``L3``.
        seed: non-negative integer (< 9000 training, ≥ 9000 held out).
        size_px: width and height of every view (px).
        n_views: number of views (view 0 is the reference of the convergence ranges).
        out_dir: output folder (created if missing).
        bias_px: magnitude of the common pointing bias (px; the per-view part is half of it);
            default 1 px. 0 gives unbiased delivered RPCs.
        datum_offset_m: systematic RPC-frame minus truth-frame height offset (m), replacing the
            tier's; a small random part is always added (see scene.json ``datum_offset_m``).
        progress: optional reporter with ``progress(fraction, stage)``.
        markers: optional list of (dx, dy) metre offsets (east, north) from the scene centre where
            a bright 1.6 m ground target on a dark 6 m square is laid (for tests).

    Returns:
        The scene.json content (also written to ``out_dir/scene.json``, last, once all rasters
        are complete).
    """
    tier, seed, size_px, n_views = check_inputs(tier, seed, size_px, n_views, bias_px, datum_offset_m)
    out = _prepare_out_dir(out_dir)
    stale = out / SCENE_FILE
    if stale.exists():  # a folder being rewritten must not look finished until it is
        stale.unlink()
    with single_threaded_blas():
        return _make(tier, seed, size_px, n_views, out, bias_px, datum_offset_m, progress, markers)


@dataclass
class _Site:
    """Where a tile lies and how it is seen: the scene centre on a cell corner, views, height band, grid."""

    region: Region
    lon: float
    lat: float
    base_h: float
    epsg: int
    x_c: float
    y_c: float
    plans: list
    h_band: tuple[float, float]
    grid: Grid


@dataclass
class _Delivery:
    """The errors of the delivered product: pointing biases (px) and datum offset (m)."""

    bias_px: float
    common: ImageBias
    relative: list[ImageBias]
    systematic: float
    random_part: float

    @property
    def datum(self) -> float:
        return self.systematic + self.random_part


def _make(tier: Tier, seed: int, size_px: int, n_views: int, out: Path, bias_px, datum_offset_m, progress,
          markers) -> dict:
    rng = _rngs(tier, seed)
    _progress(progress, 0.0, "planning")
    site = _plan_site(tier, rng, size_px, n_views)

    _progress(progress, 0.05, "scene")
    cell = tier.gsd_m
    X, Y = site.grid.centres()
    surface = generate_surface(tier.style, rng["surface"], X - site.x_c, Y - site.y_c, cell, site.base_h,
                               tier.max_building_m, markers=markers, relief_scale=site.region.relief_scale)
    z = np.clip(surface.height_m, site.h_band[0] + 1.0, site.h_band[1] - 1.0)
    field = HeightField(z)
    maps = ShadingMaps(surface.albedo, surface.texture_amp, surface_normals(z, cell), sky_openness(z, cell),
                       fine_texture(rng["texture"]))
    radiometry = draw_radiometry(rng["radiometry"], n_views, tier.same_pass)
    target = geodetic_to_ecef(site.lon, site.lat, site.base_h)
    delivery = _draw_delivery(tier, rng["bias"], size_px, n_views, bias_px, datum_offset_m)

    views, unbiased_rpcs, lit_cache = [], [], {}
    for i, plan in enumerate(site.plans):
        span = 0.85 / n_views
        _progress(progress, 0.1 + span * i, f"rendering view {i}")
        sun_az_grid = _grid_azimuth(site.lon, site.lat, site.epsg, plan.sun_azimuth_deg)
        key = (round(sun_az_grid, 6), round(plan.sun_elevation_deg, 6))
        if key not in lit_cache:
            lit_cache[key] = sun_visibility(z, cell, *key)
        image, truth = render_view(plan.camera, site.grid, field, maps, lit_cache[key],
                                   sun_vector(*key), plan.angles["zenith_deg"], radiometry[i], rng["noise"])
        _progress(progress, 0.1 + span * (i + 0.8), f"fitting RPC {i}")
        view, rpc_true = _deliver_view(out, i, plan, image, truth, radiometry[i], site, delivery, size_px)
        views.append(view)
        unbiased_rpcs.append(rpc_true)

    _progress(progress, 0.95, "writing")
    write_geotiff(out / "truth_dsm.tif", z.astype(np.float32), crs=f"EPSG:{site.epsg}",
                  transform=site.grid.transform, nodata=NODATA, units="metre",
                  tags={"GEORAY_SYNTH": f"{tier.name} seed {seed}", "VERTICAL": "WGS84 ellipsoid, truth frame"})
    # the cover class of every truth cell, for scores by land cover (georay score --classes)
    write_geotiff(out / "truth_classes.tif", surface.label.astype(np.uint8), crs=f"EPSG:{site.epsg}",
                  transform=site.grid.transform, nodata=None, overviews=False, tags={"GEORAY_SYNTH": f"{tier.name} seed {seed}",
                                                       "GEORAY_CLASS_CONVENTION": "georay-synth"})
    pairs = _pairs(views, unbiased_rpcs, size_px, site.base_h + delivery.datum, target)
    scene = _scene_record(tier, seed, size_px, n_views, site, delivery, z, surface, views, pairs)
    write_json(out / SCENE_FILE, scene)
    _progress(progress, 1.0, "done")
    return scene


def _plan_site(tier: Tier, rng: dict[str, np.random.Generator], size_px: int, n_views: int) -> _Site:
    """Draw the region and the scene centre (snapped to a cell corner), plan the views, cover them with a grid."""
    region = tier.regions[int(rng["place"].integers(len(tier.regions)))]
    lon = region.lon + rng["place"].uniform(-region.jitter_deg, region.jitter_deg)
    lat = region.lat + rng["place"].uniform(-region.jitter_deg, region.jitter_deg)
    base_h = float(rng["place"].uniform(*region.base_h_m))
    epsg = utm_epsg(lon, lat)
    cell = tier.gsd_m
    x_c, y_c = (float(v) for v in lonlat_to_utm(lon, lat, epsg))
    x_c, y_c = float(np.round(x_c / cell) * cell), float(np.round(y_c / cell) * cell)  # on a cell corner
    lon, lat = (float(v) for v in utm_to_lonlat(x_c, y_c, epsg))
    plans = plan_views(tier, rng["views"], lon, lat, base_h, size_px, n_views)
    bound = _RELIEF_BOUND_M[tier.style] * region.relief_scale
    h_band = (base_h - bound, base_h + bound + tier.max_building_m + 5.0)
    grid = _grid_for(plans, epsg, x_c, y_c, cell, h_band)
    return _Site(region, lon, lat, base_h, epsg, x_c, y_c, plans, h_band, grid)


def _draw_delivery(tier: Tier, rng: np.random.Generator, size_px: int, n_views: int, bias_px,
                   datum_offset_m) -> _Delivery:
    """Pointing bias (a common one and one per view, about the image centre) and datum offset of the product."""
    centre = (size_px / 2, size_px / 2)
    b = 1.0 if bias_px is None else float(bias_px)
    common = _draw_bias(rng, b, centre)
    relative = [_draw_bias(rng, 0.5 * b, centre) for _ in range(n_views)]
    systematic = tier.datum_systematic_m if datum_offset_m is None else float(datum_offset_m)
    random_part = float(np.clip(rng.normal(0.0, tier.datum_random_m), -2 * tier.datum_random_m,
                                2 * tier.datum_random_m))
    return _Delivery(b, common, relative, systematic, random_part)


def _deliver_view(out: Path, i: int, plan, image: np.ndarray, truth: np.ndarray, radiometry: Radiometry,
                  site: _Site, delivery: _Delivery, size_px: int) -> tuple[dict, RPCModel]:
    """Fit view ``i``'s RPCs (true and delivered), write its image and truth view; (scene.json record, true RPC)."""
    total = delivery.common.compose(delivery.relative[i])
    rpc_true, fit_true = fit_rpc(plan.camera, site.h_band, delivery.datum, None)
    rpc_delivered, fit_delivered = fit_rpc(plan.camera, site.h_band, delivery.datum, total)
    worst = max(fit_true.max_px, fit_delivered.max_px)
    if worst > MAX_FIT_ERROR_PX:
        raise RuntimeError(f"RPC fit of view {i} misses the rigorous model by {worst:.3g} px "
                           f"(more than {MAX_FIT_ERROR_PX} px)")
    write_view(out / f"view_{i}.tif", image, rpc_delivered)
    write_truth_view(out / f"truth_view_{i}.tif", truth)
    inc_zen, inc_az = rpc_true.incidence_angles(size_px / 2, size_px / 2, site.base_h + delivery.datum)
    valid = np.isfinite(truth)
    return {
        "image": f"view_{i}.tif", "truth": f"truth_view_{i}.tif",
        "off_nadir_deg": plan.angles["off_nadir_deg"], "azimuth_deg": plan.angles["azimuth_deg"],
        "zenith_deg": plan.angles["zenith_deg"],
        "incidence": {"zenith_deg": float(inc_zen), "azimuth_deg": float(inc_az)},
        "acquisition_time_utc": plan.time_utc.isoformat().replace("+00:00", "Z"),
        "date": plan.time_utc.date().isoformat(),
        "orbit_altitude_m": plan.angles["altitude_m"], "slant_range_m": plan.angles["slant_range_m"],
        "sun": {"azimuth_deg": plan.sun_azimuth_deg, "elevation_deg": plan.sun_elevation_deg},
        "bias": {"common": delivery.common.to_dict(), "relative": delivery.relative[i].to_dict(),
                 "total": total.to_dict()},
        "rpc_unbiased": rpc_true.to_dict(),
        "rpc_fit": {"delivered": fit_delivered.to_dict(), "unbiased": fit_true.to_dict()},
        "radiometry": radiometry.to_dict(),
        "dn": {"min": int(image.min()), "median": float(np.median(image)), "max": int(image.max())},
        "truth_valid_fraction": float(valid.mean()),
        "sensor": plan.camera.to_dict(),
    }, rpc_true


def _pairs(views: list[dict], rpcs: list[RPCModel], size_px: int, h_rpc: float, target) -> list[dict]:
    """Convergence angle and disparity rate at the image centre of every pair of views."""
    pairs = []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            rho, dq = disparity_rate(rpcs[i], rpcs[j], size_px / 2, size_px / 2, h_rpc)
            ci, cj = (PushbroomCamera.from_dict(views[k]["sensor"]) for k in (i, j))
            conv = convergence_deg(ci.orbit.position(ci.t_centre_s), cj.orbit.position(cj.t_centre_s), target)
            pairs.append({"ref": i, "src": j, "convergence_deg": conv, "disparity_rate_px_per_m": float(rho),
                          "dq_dh_px_per_m": [float(v) for v in dq]})
    return pairs


def _datum_convention(systematic: float) -> str:
    """scene.json's words for the tile's datum offset."""
    if systematic == 0.0:
        return ("zero-mean: a random vendor bias per tile, which ground control fixes; no fixed per-tier offset "
                "(no image can reveal one)")
    return (f"a fixed {systematic:+.2f} m asked for (--datum-offset-m: a benchmark whose truth sits a constant "
            "away from its RPCs; one control point fixes it) plus the zero-mean random part")


def _scene_record(tier: Tier, seed: int, size_px: int, n_views: int, site: _Site, delivery: _Delivery,
                  z: np.ndarray, surface, views: list[dict], pairs: list[dict]) -> dict:
    """The scene.json content."""
    label_counts = np.bincount(surface.label.ravel(), minlength=len(CLASS_NAMES) + 1)
    grid, plans, h_band, datum = site.grid, site.plans, site.h_band, delivery.datum
    return {
        "format": FORMAT, "tier": tier.name, "seed": seed,
        "split": "held_out" if seed >= HELD_OUT_SEED else "train",
        "region": site.region.name, "style": tier.style,
        "centre": {"lon": site.lon, "lat": site.lat, "h_m": site.base_h, "utm_x_m": float(site.x_c),
                   "utm_y_m": float(site.y_c)},
        "utm_epsg": site.epsg, "gsd_m": tier.gsd_m, "size_px": [size_px, size_px], "n_views": n_views,
        "sun": {"azimuth_deg": plans[0].sun_azimuth_deg, "elevation_deg": plans[0].sun_elevation_deg},
        "height_range_m": {"min": float(z.min()), "max": float(z.max())},
        "rpc_height_range_m": {"min": h_band[0] + datum, "max": h_band[1] + datum},
        "datum_offset_m": {"systematic": delivery.systematic, "random": delivery.random_part, "total": datum,
                           "meaning": "h_rpc = h_truth + total",
                           "convention": _datum_convention(delivery.systematic)},
        "bias_px": delivery.bias_px,
        "classes": {"file": "truth_classes.tif", "convention": "georay-synth",
                    "codes": {str(k): name for k, name in CLASS_NAMES.items()}},
        "dsm": {"file": "truth_dsm.tif", "width": grid.width, "height": grid.height, "cell_m": tier.gsd_m,
                "west_m": float(grid.west_m), "north_m": float(grid.north_m)},
        "cover": {CLASS_NAMES[k]: float(label_counts[k] / surface.label.size) for k in CLASS_NAMES},
        "counts": surface.counts,
        "markers": [_marker_record(m, site.x_c, site.y_c, site.epsg) for m in surface.markers],
        "views": views, "pairs": pairs,
    }


def _marker_record(m: dict, x_c: float, y_c: float, epsg: int) -> dict:
    lon, lat = utm_to_lonlat(x_c + m["dx_m"], y_c + m["dy_m"], epsg)
    return {"lon": float(lon), "lat": float(lat), "h_truth_m": m["ground_h_m"], "dx_m": m["dx_m"], "dy_m": m["dy_m"]}


def load_scene(path) -> dict:
    """Read a tile's ``scene.json`` (a folder or the file itself).

    Raises:
        BadInput: no scene.json there, or not a GeoRay synthetic scene.
    """
    p = Path(path)
    if p.is_dir():
        p = p / SCENE_FILE
    if not p.is_file():
        raise BadInput(f"{p}: no scene.json; give a folder written by 'georay synth'")
    try:
        scene = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"{p}: not a valid scene.json ({exc})") from None
    if scene.get("format") != FORMAT:
        raise BadInput(f"{p}: format {scene.get('format')!r} is not {FORMAT!r}")
    return scene


def scene_cameras(scene: dict) -> list[PushbroomCamera]:
    """The rigorous (truth-frame, unbiased) cameras of a loaded scene, one per view."""
    return [PushbroomCamera.from_dict(v["sensor"]) for v in scene["views"]]


def scene_unbiased_rpcs(scene: dict) -> list[RPCModel]:
    """The true cameras as RPCs in the RPC height frame, without pointing bias."""
    return [RPCModel.from_dict(v["rpc_unbiased"]) for v in scene["views"]]
