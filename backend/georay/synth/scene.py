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
import warnings
from pathlib import Path

import numpy as np

from georay.camera.geodesy import lonlat_to_utm, utm_epsg, utm_to_lonlat
from georay.camera.rpc import ImageBias, RPCModel, disparity_rate
from georay.errors import BadInput
from georay.io import NODATA, atomic_output, write_geotiff
from georay.synth._threads import single_threaded_blas
from georay.synth.render import (
    Grid,
    HeightField,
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
from georay.synth.tiers import HELD_OUT_SEED, TIERS, Tier, check_seed, get_tier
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
    return Grid(cx - nx / 2 * cell, cy + ny / 2 * cell, cell, nx, ny, epsg)


def _grid_azimuth(lon: float, lat: float, epsg: int, azimuth_deg: float) -> float:
    """A true azimuth (deg) as an azimuth from UTM grid north (removes meridian convergence)."""
    x0, y0 = lonlat_to_utm(lon, lat, epsg)
    x1, y1 = lonlat_to_utm(lon, lat + 1e-3, epsg)
    convergence = np.degrees(np.arctan2(float(x1 - x0), float(y1 - y0)))
    return float((azimuth_deg - convergence) % 360.0)


def _write_view(path: Path, image: np.ndarray, rpc: RPCModel) -> None:
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    h, w = image.shape
    profile = dict(driver="GTiff", width=w, height=h, count=1, dtype="uint16", compress="deflate",
                   predictor=2)
    if w >= 256 and h >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with atomic_output(path) as tmp:
            with rasterio.open(tmp, "w", **profile) as dst:
                dst.write(image, 1)
                dst.update_tags(ns="RPC", **rpc.to_gdal_dict())
                dst.set_band_description(1, "panchromatic counts (12-bit)")


def _write_truth_view(path: Path, truth: np.ndarray) -> None:
    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        write_geotiff(path, truth.astype(np.float32), crs=None, transform=None, nodata=NODATA,
                      overviews=False, units="metre",
                      band_descriptions=["truth-frame height of the first surface hit (m above WGS84 ellipsoid)"])


def _write_json(path: Path, obj: dict) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n", encoding="utf-8")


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


def _make(tier: Tier, seed: int, size_px: int, n_views: int, out: Path, bias_px, datum_offset_m, progress,
          markers) -> dict:
    rng = _rngs(tier, seed)
    _progress(progress, 0.0, "planning")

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

    _progress(progress, 0.05, "scene")
    X, Y = grid.centres()
    surface = generate_surface(tier.style, rng["surface"], X - x_c, Y - y_c, cell, base_h, tier.max_building_m,
                               markers=markers, relief_scale=region.relief_scale)
    z = np.clip(surface.height_m, h_band[0] + 1.0, h_band[1] - 1.0)
    field = HeightField(z)
    maps = ShadingMaps(surface.albedo, surface.texture_amp, surface_normals(z, cell), sky_openness(z, cell),
                       fine_texture(rng["texture"]))
    radiometry = draw_radiometry(rng["radiometry"], n_views, tier.same_pass)
    target = geodetic_to_ecef(lon, lat, base_h)

    # pointing bias and datum offset of the delivered product
    centre = (size_px / 2, size_px / 2)
    b = 1.0 if bias_px is None else float(bias_px)
    common = _draw_bias(rng["bias"], b, centre)
    relative = [_draw_bias(rng["bias"], 0.5 * b, centre) for _ in range(n_views)]
    systematic = tier.datum_systematic_m if datum_offset_m is None else float(datum_offset_m)
    random_part = float(np.clip(rng["bias"].normal(0.0, tier.datum_random_m), -2 * tier.datum_random_m,
                                2 * tier.datum_random_m))
    datum = systematic + random_part

    views, unbiased_rpcs, lit_cache = [], [], {}
    for i, plan in enumerate(plans):
        span = 0.85 / n_views
        _progress(progress, 0.1 + span * i, f"rendering view {i}")
        sun_az_grid = _grid_azimuth(lon, lat, epsg, plan.sun_azimuth_deg)
        key = (round(sun_az_grid, 6), round(plan.sun_elevation_deg, 6))
        if key not in lit_cache:
            lit_cache[key] = sun_visibility(z, cell, *key)
        image, truth = render_view(plan.camera, grid, field, maps, lit_cache[key],
                                   sun_vector(*key), plan.angles["zenith_deg"], radiometry[i], rng["noise"])
        _progress(progress, 0.1 + span * (i + 0.8), f"fitting RPC {i}")
        total = common.compose(relative[i])
        rpc_true, fit_true = fit_rpc(plan.camera, h_band, datum, None)
        rpc_delivered, fit_delivered = fit_rpc(plan.camera, h_band, datum, total)
        worst = max(fit_true.max_px, fit_delivered.max_px)
        if worst > MAX_FIT_ERROR_PX:
            raise RuntimeError(f"RPC fit of view {i} misses the rigorous model by {worst:.3g} px "
                               f"(more than {MAX_FIT_ERROR_PX} px)")
        _write_view(out / f"view_{i}.tif", image, rpc_delivered)
        _write_truth_view(out / f"truth_view_{i}.tif", truth)
        unbiased_rpcs.append(rpc_true)
        inc_zen, inc_az = rpc_true.incidence_angles(size_px / 2, size_px / 2, base_h + datum)
        valid = np.isfinite(truth)
        views.append({
            "image": f"view_{i}.tif", "truth": f"truth_view_{i}.tif",
            "off_nadir_deg": plan.angles["off_nadir_deg"], "azimuth_deg": plan.angles["azimuth_deg"],
            "zenith_deg": plan.angles["zenith_deg"],
            "incidence": {"zenith_deg": float(inc_zen), "azimuth_deg": float(inc_az)},
            "acquisition_time_utc": plan.time_utc.isoformat().replace("+00:00", "Z"),
            "date": plan.time_utc.date().isoformat(),
            "orbit_altitude_m": plan.angles["altitude_m"], "slant_range_m": plan.angles["slant_range_m"],
            "sun": {"azimuth_deg": plan.sun_azimuth_deg, "elevation_deg": plan.sun_elevation_deg},
            "bias": {"common": common.to_dict(), "relative": relative[i].to_dict(), "total": total.to_dict()},
            "rpc_unbiased": rpc_true.to_dict(),
            "rpc_fit": {"delivered": fit_delivered.to_dict(), "unbiased": fit_true.to_dict()},
            "radiometry": radiometry[i].to_dict(),
            "dn": {"min": int(image.min()), "median": float(np.median(image)), "max": int(image.max())},
            "truth_valid_fraction": float(valid.mean()),
            "sensor": plan.camera.to_dict(),
        })

    _progress(progress, 0.95, "writing")
    write_geotiff(out / "truth_dsm.tif", z.astype(np.float32), crs=f"EPSG:{epsg}",
                  transform=_affine(grid), nodata=NODATA, units="metre",
                  tags={"GEORAY_SYNTH": f"{tier.name} seed {seed}", "VERTICAL": "WGS84 ellipsoid, truth frame"})
    pairs = []
    h_rpc = base_h + datum
    for i in range(n_views):
        for j in range(i + 1, n_views):
            rho, dq = disparity_rate(unbiased_rpcs[i], unbiased_rpcs[j], size_px / 2, size_px / 2, h_rpc)
            ci, cj = (PushbroomCamera.from_dict(views[k]["sensor"]) for k in (i, j))
            conv = convergence_deg(ci.orbit.position(ci.t_centre_s), cj.orbit.position(cj.t_centre_s), target)
            pairs.append({"ref": i, "src": j, "convergence_deg": conv, "disparity_rate_px_per_m": float(rho),
                          "dq_dh_px_per_m": [float(v) for v in dq]})
    label_counts = np.bincount(surface.label.ravel(), minlength=len(CLASS_NAMES) + 1)
    scene = {
        "format": FORMAT, "tier": tier.name, "seed": seed,
        "split": "held_out" if seed >= HELD_OUT_SEED else "train",
        "region": region.name, "style": tier.style,
        "centre": {"lon": lon, "lat": lat, "h_m": base_h, "utm_x_m": float(x_c), "utm_y_m": float(y_c)},
        "utm_epsg": epsg, "gsd_m": tier.gsd_m, "size_px": [size_px, size_px], "n_views": n_views,
        "sun": {"azimuth_deg": plans[0].sun_azimuth_deg, "elevation_deg": plans[0].sun_elevation_deg},
        "height_range_m": {"min": float(z.min()), "max": float(z.max())},
        "rpc_height_range_m": {"min": h_band[0] + datum, "max": h_band[1] + datum},
        "datum_offset_m": {"systematic": systematic, "random": random_part, "total": datum,
                           "meaning": "h_rpc = h_truth + total"},
        "bias_px": b,
        "dsm": {"file": "truth_dsm.tif", "width": grid.nx, "height": grid.ny, "cell_m": cell,
                "west_m": float(grid.x0), "north_m": float(grid.y0)},
        "cover": {CLASS_NAMES[k]: float(label_counts[k] / surface.label.size) for k in CLASS_NAMES},
        "counts": surface.counts,
        "markers": [_marker_record(m, x_c, y_c, epsg) for m in surface.markers],
        "views": views, "pairs": pairs,
    }
    _write_json(out / SCENE_FILE, scene)
    _progress(progress, 1.0, "done")
    return scene


def _affine(grid: Grid):
    from rasterio.transform import from_origin

    return from_origin(grid.x0, grid.y0, grid.cell_m, grid.cell_m)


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
