"""Damaged inputs end in a clear BadInput within seconds: the LAS/LAZ reader and the RPC readers.

Each reader gets truncated, bit-flipped and wrong-count variants of good files (real RPC files
from ../shared/data, small LAS/LAZ made here with laspy, and the reported case: ``LASF`` and
4000 random bytes, which used to hang with memory growing by gigabytes). The cases run in one
child process, one after another, under a memory limit; the test stops it and names the case
that runs past :data:`CASE_TIMEOUT_S` or kills it. Every case must raise BadInput or succeed.
"""

from __future__ import annotations

import json
import os
import queue
import random
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from .conftest import PAIR, RPC_FILES

CASE_TIMEOUT_S = 10.0
MEMORY_LIMIT_BYTES = 4 * 2**30
RPC_SOURCES = ["rpc_IKONOS.txt", "20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn_RPC.TXT",
               "rpc_PLEIADES.xml", "rpc_WV2.xml", "JAX_068_001_RGB.json"]

# the child: run each case of the manifest, one JSON line before and after it
WORKER = r"""
import json, resource, sys, time, traceback
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[2]), int(sys.argv[2])))
from georay.camera.rpc_readers import load_rpc
from georay.errors import BadInput
from georay.evaluation.point_cloud import grid_point_cloud
from georay.grid import Grid

grid = Grid.north_up(32740, 300000.0, 7650000.0, 1.0, 64, 64)
for case in json.load(open(sys.argv[1])):
    print(json.dumps({"start": case["name"]}), flush=True)
    t0 = time.monotonic()
    try:
        if case["reader"] == "las":
            grid_point_cloud(case["path"], grid, "EPSG:32740")
        else:
            load_rpc(case["path"])
        outcome = "ok"
    except BadInput as exc:
        outcome = "BadInput"
    except BaseException as exc:
        outcome = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    print(json.dumps({"case": case["name"], "outcome": outcome, "s": time.monotonic() - t0}), flush=True)
"""


def _las(path: Path, version: str, fmt: int, compress: bool, n: int = 2000) -> Path:
    """A small valid LAS/LAZ on the worker's grid (UTM 40S), with a CRS in its header."""
    import laspy
    from pyproj import CRS

    rng = np.random.default_rng(fmt)
    header = laspy.LasHeader(point_format=fmt, version=version)
    header.scales, header.offsets = [0.01] * 3, [300000.0, 7650000.0, 0.0]
    header.add_crs(CRS.from_epsg(32740))
    las = laspy.LasData(header)
    las.x, las.y = 300000.0 + rng.uniform(0, 64, n), 7650000.0 - rng.uniform(0, 64, n)
    las.z, las.classification = rng.uniform(2000, 2100, n), rng.integers(0, 10, n).astype(np.uint8)
    las.write(str(path), do_compress=compress)
    return path


def _flip(data: bytes, rng: random.Random, lo: int = 0, hi: int | None = None) -> bytes:
    b = bytearray(data)
    i = rng.randrange(lo, min(hi or len(b), len(b)))
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def _patch(data: bytes, offset: int, fmt: str, value) -> bytes:
    import struct

    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def _las_variants(data: bytes, rng: random.Random) -> dict[str, bytes]:
    """Truncations, header fields set wrong (counts, sizes, offsets, format, scale) and bit flips."""
    import struct

    offset = struct.unpack_from("<I", data, 96)[0]
    out = {f"truncated to {n} bytes": data[:n] for n in (3, 100, 226, 300, offset - 1, offset + 7,
                                                          (offset + len(data)) // 2, len(data) - 1)}
    wrong = {"version 1.9": (25, "<B", 9), "version 2.0": (24, "<B", 2), "header size 100": (94, "<H", 100),
             "header size 65535": (94, "<H", 65535), "offset to points 0": (96, "<I", 0),
             "offset past the end": (96, "<I", len(data) + 1), "4e9 VLRs": (100, "<I", 4_000_000_000),
             "one VLR too many": (100, "<I", struct.unpack_from("<I", data, 100)[0] + 1),
             "point format 11": (104, "<B", 11), "format bits 6 and 7": (104, "<B", data[104] | 0xC0),
             "record length 65535": (105, "<H", 65535), "record length 1": (105, "<H", 1),
             "legacy count 4e9": (107, "<I", 4_000_000_000), "legacy count x1000": (107, "<I", 2_000_000),
             "x scale 0": (131, "<d", 0.0), "z scale NaN": (147, "<d", float("nan"))}
    if data[25] == 4:
        wrong.update({"64-bit count 1e15": (247, "<Q", 10**15), "64-bit count x1000": (247, "<Q", 2_000_000),
                      "1e9 EVLRs": (243, "<I", 10**9)})
    if data[104] & 0x80:
        wrong.update({"chunk table offset past the end": (offset, "<q", len(data) + 10),
                      "chunk table offset 0": (offset, "<q", 0)})
    out.update({name: _patch(data, *spec) for name, spec in wrong.items()})
    out.update({f"header bit flip {k}": _flip(data, rng, 0, offset) for k in range(25)})
    out.update({f"point bit flip {k}": _flip(data, rng, offset) for k in range(8)})
    return out


def _rpc_wrong_counts(name: str, text: str) -> dict[str, str]:
    """A coefficient list one short and one long, in the file's own syntax."""
    if name.endswith(".json"):
        doc = json.loads(text)
        short, long = json.loads(text), json.loads(text)
        short["rpc"]["row_num"].pop()
        long["rpc"]["col_den"].append(1.0)
        doc["rpc"]["row_offset"] = "many"
        return {"19 coefficients": json.dumps(short), "21 coefficients": json.dumps(long),
                "offset not a number": json.dumps(doc)}
    if "<LINENUMCOEF>" in text:
        return {"19 coefficients": re.sub(r"\s+\S+</LINENUMCOEF>", "</LINENUMCOEF>", text, count=1),
                "21 coefficients": text.replace("</SAMPDENCOEF>", " 1.0</SAMPDENCOEF>", 1),
                "offset not a number": re.sub(r"<LINEOFFSET>[^<]*", "<LINEOFFSET>1.2.3", text, count=1)}
    last = list(re.finditer(r"[^\n]*LINE_NUM_COEFF_20[^\n]*\n", text))[-1]  # DIMAP: the inverse model's
    return {"19 coefficients": text[:last.start()] + text[last.end():],
            "21 coefficients": text.replace("LINE_NUM_COEFF_20", "LINE_NUM_COEFF_21", 1),
            "offset not a number": re.sub(r"(LINE_OFF>?:?\s*)[-+0-9.eE]+", r"\g<1>1.2.3", text, count=1)}


def _rpc_variants(name: str, data: bytes, rng: random.Random) -> dict[str, bytes]:
    out = {f"truncated to {frac:.0%}": data[: int(len(data) * frac)] for frac in (0.0, 0.05, 0.3, 0.6, 0.95, 0.999)}
    out.update({f"bit flip {k}": _flip(data, rng) for k in range(25)})
    out.update({k: v.encode() for k, v in _rpc_wrong_counts(name, data.decode()).items()})
    return out


def _cases(tmp_path: Path) -> list[dict]:
    rng = random.Random(7)
    cases = []

    def add(reader, name, suffix, data):
        path = tmp_path / f"case_{len(cases):04d}{suffix}"
        path.write_bytes(data)
        cases.append({"reader": reader, "name": name, "path": str(path)})

    for seed in range(3):  # the reported case
        add("las", f"LASF + 4000 random bytes (seed {seed})", ".las", b"LASF" + np.random.default_rng(seed).bytes(4000))
    for version, fmt, compress in (("1.2", 1, False), ("1.4", 6, False), ("1.2", 3, True), ("1.4", 6, True)):
        suffix = ".laz" if compress else ".las"
        good = _las(tmp_path / f"good_{version}_{fmt}{suffix}", version, fmt, compress).read_bytes()
        add("las", f"LAS {version} format {fmt}{' LAZ' if compress else ''}: intact", suffix, good)
        for label, data in _las_variants(good, rng).items():
            add("las", f"LAS {version} format {fmt}{' LAZ' if compress else ''}: {label}", suffix, data)
    for name in RPC_SOURCES:
        data = (RPC_FILES / name).read_bytes()
        suffix = "_RPC.TXT" if name.endswith("_RPC.TXT") else Path(name).suffix
        add("rpc", f"{name}: intact", suffix, data)
        for label, variant in _rpc_variants(name, data, rng).items():
            add("rpc", f"{name}: {label}", suffix, variant)
    tif = (PAIR / "img_01.tif").read_bytes()
    for frac in (0.001, 0.01, 0.5):
        add("rpc", f"img_01.tif truncated to {frac:.1%}", ".tif", tif[: int(len(tif) * frac)])
    for k in range(4):
        add("rpc", f"img_01.tif header bit flip {k}", ".tif", _flip(tif, rng, 0, 4096))
    return cases


def _run_cases(manifest: Path):
    """Yield (case name, outcome) from the child, failing on a case that hangs or kills it."""
    stderr = open(manifest.with_suffix(".stderr"), "w+")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")  # no per-core buffers under the limit
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(manifest), str(MEMORY_LIMIT_BYTES)],
                            stdout=subprocess.PIPE, stderr=stderr, text=True, env=env)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)], daemon=True).start()
    current = "(starting)"
    try:
        while True:
            try:
                line = lines.get(timeout=CASE_TIMEOUT_S + 20 * (current == "(starting)"))
            except queue.Empty:
                pytest.fail(f"{current}: still running after {CASE_TIMEOUT_S:g} s (a reader hangs)")
            if line is None:
                break
            event = json.loads(line)
            if "start" in event:
                current = event["start"]
            else:
                yield event
                current = "(between cases)"
    finally:
        proc.kill()
        proc.wait()
        stderr.seek(0)
        tail = stderr.read()[-2000:]
        stderr.close()
    if current != "(between cases)":
        pytest.fail(f"{current}: the reader process died (exit code {proc.returncode}), e.g. out of memory:\n{tail}")


def test_damaged_point_clouds_and_rpc_files_end_in_bad_input_within_seconds(tmp_path):
    cases = _cases(tmp_path)
    manifest = tmp_path / "cases.json"
    manifest.write_text(json.dumps(cases))
    results = {event["case"]: event for event in _run_cases(manifest)}
    assert len(results) == len(cases)
    wrong = [f"{name}: {r['outcome']}" for name, r in results.items() if r["outcome"] not in ("ok", "BadInput")]
    assert not wrong, "not a BadInput:\n" + "\n".join(wrong)
    slow = [f"{name}: {r['s']:.1f} s" for name, r in results.items() if r["s"] > 5.0]
    assert not slow, "slow:\n" + "\n".join(slow)
    intact = [r["outcome"] for name, r in results.items() if name.endswith(": intact")]
    assert intact == ["ok"] * len(intact)
    # what is surely damaged is refused (LAS 1.4 reads the 64-bit count, not the legacy one)
    refused = ("LASF +", "4e9 VLRs", "1e15", "1e9 EVLRs", "64-bit count x1000", "LAS 1.2 format 1: legacy count",
               "LAS 1.2 format 3 LAZ: legacy count", "version", "point format 11", "record length", "scale",
               "offset", "truncated to 3 bytes", "coefficients")
    for name, r in results.items():
        if any(key in name for key in refused):
            assert r["outcome"] == "BadInput", name
