"""``georay score``: SatGauge metrics of a DSM (and σ) against a reference raster or LAS/LAZ.

One DSM (``--dsm``, ``--reference``) or many tiles (``--tiles list.csv`` or a folder). Writes a
JSON with every number and the inputs and datums used (``--out-json``), optionally a
self-contained HTML report (``--out-html``) and the error raster DSM − reference
(``--out-error``; with ``--tiles`` a folder receiving ``<method>_<tile>_error.tif``). The field's
metrics come per slope bin and, with a class raster (``--classes``), per land-cover group;
``--mask-water`` leaves water out of every metric; ``--coreg nuth-kaab`` reports xDEM's Nuth & Kääb
shift beside the bounded alignment's. Definitions: :mod:`georay.evaluation.score`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "score"
HELP = "score a DSM (and its σ) against a reference DSM or lidar point cloud (SatGauge metrics)"


def add_arguments(parser) -> None:
    """Declare the command's options."""
    from georay.evaluation.alignment import DEFAULT_MAX_SHIFT_M
    from georay.evaluation.coreg_xdem import COREG_METHODS
    from georay.evaluation.land_cover import CONVENTIONS

    parser.add_argument("--dsm", help="DSM GeoTIFF to score (heights in metres)")
    parser.add_argument("--sigma", help="σ raster (1-sigma height uncertainty, metres) on the DSM's grid")
    parser.add_argument("--reference", help="reference: a raster DSM in any CRS, or a .las/.laz point cloud")
    parser.add_argument("--reference-crs", help="CRS of the reference when its file has none, or to override it (e.g. EPSG:32640)")
    parser.add_argument("--reference-datum", choices=("ellipsoid", "egm96"),
                        help="vertical datum of the reference (default: its VERTICAL_DATUM tag or compound CRS, else ellipsoid)")
    parser.add_argument("--dsm-datum", choices=("ellipsoid", "egm96"),
                        help="vertical datum of the DSM (default: its VERTICAL_DATUM tag, else ellipsoid)")
    parser.add_argument("--k", type=int, default=None,
                        help="control budget: control points applied to the DSM (label; default: the DSM's "
                             "GEORAY_CONTROL_K tag written by georay control, 0 for an uncorrected DSM)")
    parser.add_argument("--max-shift-m", type=float, default=DEFAULT_MAX_SHIFT_M,
                        help=f"half-size of the alignment's x/y search window in metres (default {DEFAULT_MAX_SHIFT_M:g}; 0: z only)")
    parser.add_argument("--coreg", choices=COREG_METHODS,
                        help="also run the field's coregistration on the same DSM and reference and report its shift "
                             "beside the bounded search's (nuth-kaab: Nuth & Kääb 2011 through xDEM; needs "
                             "pip install 'georay[coreg]')")
    parser.add_argument("--classes", help="land-cover class raster (DFC2019 *_CLS.tif codes: 2 ground, 5 high vegetation, "
                                          "6 building, 9 water, 17 bridge, 65 unlabelled), any grid/CRS: metrics per "
                                          "class; with --tiles a 'classes' column or <tile>_classes.tif instead")
    parser.add_argument("--classes-convention", choices=CONVENTIONS,
                        help="codes of the class raster (default: its GEORAY_CLASS_CONVENTION tag, else dfc2019)")
    parser.add_argument("--mask-water", action="store_true",
                        help="leave the water cells of the class raster out of every metric (Sat-NeRF protocol)")
    parser.add_argument("--tiles", help="CSV with columns dsm,sigma,reference[,method,tile,classes], or a folder of <tile>_dsm.tif")
    parser.add_argument("--out-json", required=True, help="JSON file with every metric and the inputs used")
    parser.add_argument("--out-html", help="self-contained HTML report")
    parser.add_argument("--out-error", help="error raster GeoTIFF (DSM − reference); a folder with --tiles")


def _check_outputs(args) -> None:
    from georay.errors import BadInput

    for option, value in (("--out-json", args.out_json), ("--out-html", args.out_html)):
        if value and not Path(value).resolve().parent.is_dir():
            raise BadInput(f"{option} {value}: folder {Path(value).parent} does not exist")
    if args.out_error:
        target = Path(args.out_error)
        if args.tiles and not target.is_dir():
            raise BadInput(f"--out-error {target}: with --tiles it must be an existing folder")
        if not args.tiles and not target.resolve().parent.is_dir():
            raise BadInput(f"--out-error {target}: folder {target.parent} does not exist")


def _refuse_overwrite(args, tiles=(), error_files=()) -> None:
    """No output may be an input (a DSM, σ, reference, the tile list) or another output."""
    from georay.io import refuse_overwrite

    inputs = {"--dsm": args.dsm, "--sigma": args.sigma, "--reference": args.reference, "--classes": args.classes,
              "--tiles": args.tiles}
    for key in ("dsm", "sigma", "reference", "classes"):
        inputs[f"--tiles {key}"] = [t[key] for t in tiles if t.get(key)]
    outputs = {"--out-json": args.out_json, "--out-html": args.out_html}
    outputs.update({"--out-error": args.out_error} if not args.tiles else {
        f"--out-error {Path(p).name}": str(p) for p in error_files})
    refuse_overwrite(outputs, inputs, with_companions=tuple(inputs))


def _error_name(tile: dict) -> str:
    """The error raster of one tile in the ``--out-error`` folder."""
    return f"{tile['method']}_{tile['tile']}_error.tif".replace("/", "_")


def _write_error(path, error, grid, tags) -> None:
    import numpy as np

    from georay.evaluation.report import ERROR_RANGE_TAG, error_range_m
    from georay.io import NODATA, write_geotiff

    tags = {**tags, ERROR_RANGE_TAG: f"{error_range_m(error):g}"}  # the report's and QGIS' colour range
    write_geotiff(path, error.astype(np.float32), grid.crs, grid.transform, nodata=NODATA, tags=tags,
                  band_descriptions=["DSM - reference"], units="metre")


def run(args, reporter) -> dict:
    """Score one DSM or many tiles; returns the outputs for the result event."""
    from georay.errors import BadInput

    single = args.dsm or args.reference or args.sigma
    if args.tiles and single:
        raise BadInput("give either --tiles or --dsm/--reference (with optional --sigma), not both")
    if args.tiles and args.classes:
        raise BadInput("--classes is for one DSM: with --tiles give each tile's class raster in a 'classes' column "
                       "of the CSV, or as <tile>_classes.tif beside its reference")
    if args.mask_water and not args.tiles and not args.classes:
        raise BadInput("--mask-water needs --classes FILE: the class raster that says which cells are water "
                       "(class 9 in the DFC2019 convention)")
    if not args.tiles and not (args.dsm and args.reference):
        raise BadInput("--dsm and --reference are required (or --tiles for many tiles)")
    if args.k is not None and args.k < 0:
        raise BadInput(f"--k must be a number of control points ≥ 0, not {args.k}")
    _check_outputs(args)
    if not args.tiles:
        _refuse_overwrite(args)
    return _run_tiles(args, reporter) if args.tiles else _run_single(args, reporter)


def _run_single(args, reporter) -> dict:
    from georay.evaluation import report
    from georay.evaluation.score import headline, score_files

    reporter.progress(0.0, "reading")
    result, inputs, grid = score_files(
        args.dsm, args.reference, args.sigma, args.reference_crs, args.reference_datum, args.dsm_datum,
        k=args.k, max_shift_m=args.max_shift_m, log=lambda m: reporter.log(m, "warning"),
        classes_path=args.classes, classes_convention=args.classes_convention, mask_water=args.mask_water,
        coreg=args.coreg,
    )
    reporter.progress(0.6, "report")
    page = report.single_report(result.metrics, inputs, result.error, result.error_reg) if args.out_html else None
    al = result.metrics.get("alignment")
    if al and not al["accepted"]:
        reporter.log(f"alignment rejected: {al['reason']}", "warning")
    k = inputs["k"]
    reporter.log(f"control budget k = {k} ({inputs['k_source']})", "info")
    if result.metrics["water_mask"]["applied"]:
        reporter.log(f"--mask-water: {result.metrics['water_mask']['excluded_cells']} water cells left out of every "
                     "metric (Sat-NeRF protocol)", "info")
    outputs = {"json": str(args.out_json), **headline(result.metrics), "k": k}
    if args.out_error:
        _write_error(args.out_error, result.error, grid, {"GEORAY_ERROR": "DSM - reference, metres", "CONTROL_BUDGET_K": k})
        outputs["error"] = str(args.out_error)
    if page is not None:
        report.write_text(args.out_html, page)
        outputs["html"] = str(args.out_html)
    report.write_json(args.out_json, {"k": k, "metrics": result.metrics, "inputs": inputs, "headline": headline(result.metrics)})
    reporter.progress(1.0, "done")
    return outputs


def _run_tiles(args, reporter) -> dict:
    from georay.errors import BadInput
    from georay.evaluation import report
    from georay.evaluation.reference import read_tiles
    from georay.evaluation.score import headline, score_files
    from georay.evaluation.summary import summarize_tiles

    tiles = read_tiles(args.tiles)
    unclassed = [t["tile"] for t in tiles if not t["classes"]]
    if args.mask_water and unclassed:
        raise BadInput(f"--mask-water needs every tile's class raster; tile(s) {', '.join(unclassed[:5])} have none: "
                       f"add a 'classes' column to {args.tiles} or put <tile>_classes.tif beside the reference")
    _refuse_overwrite(args, tiles, [Path(args.out_error) / _error_name(t) for t in tiles] if args.out_error else [])
    rows, details, errors = [], [], []
    for i, t in enumerate(tiles):
        reporter.progress(0.9 * i / len(tiles), f"tile {t['tile']}")
        result, inputs, grid = score_files(
            t["dsm"], t["reference"], t["sigma"], args.reference_crs, args.reference_datum, args.dsm_datum,
            k=args.k, max_shift_m=args.max_shift_m, log=lambda m: reporter.log(m, "warning"),
            classes_path=t["classes"], classes_convention=args.classes_convention, mask_water=args.mask_water,
            coreg=args.coreg,
        )
        rows.append({"method": t["method"], "tile": t["tile"], "k": inputs["k"], **headline(result.metrics)})
        details.append({"method": t["method"], "tile": t["tile"], "metrics": result.metrics, "inputs": inputs})
        if args.out_error:
            errors.append((Path(args.out_error) / _error_name(t), result.error, grid))
    summary = summarize_tiles(rows)
    k = args.k if args.k is not None else max((r["k"] for r in rows), default=0)
    if len({r["k"] for r in rows}) > 1:
        reporter.log(f"the tiles' DSMs carry different control budgets {sorted({r['k'] for r in rows})}: "
                     f"the summary is labelled k = {k}; give --k to label them alike", "warning")
    reporter.progress(0.9, "report")
    inputs = {"tiles": str(args.tiles), "reference_crs": args.reference_crs, "reference_datum": args.reference_datum,
              "dsm_datum": args.dsm_datum, "max_shift_m": args.max_shift_m, "k": k, "mask_water": args.mask_water,
              "coreg": args.coreg,
              "per_tile": [{"method": d["method"], "tile": d["tile"], **d["inputs"]} for d in details]}
    page = report.tiles_report(rows, summary, inputs, k) if args.out_html else None
    outputs = {"json": str(args.out_json), "n_tiles": len(rows), "k": k,
               "methods": {m: {key: v["mean"] for key, v in s["means"].items()} for m, s in summary["methods"].items()}}
    for path, error, grid in errors:
        _write_error(path, error, grid, {"GEORAY_ERROR": "DSM - reference, metres", "CONTROL_BUDGET_K": k})
    if errors:
        outputs["error"] = str(args.out_error)
    if page is not None:
        report.write_text(args.out_html, page)
        outputs["html"] = str(args.out_html)
    report.write_json(args.out_json, {"k": k, "rows": rows, "summary": summary, "tiles": details, "inputs": inputs})
    reporter.progress(1.0, "done")
    return outputs
