"""The SatGauge-synth tiers: where a tile lies, what it looks like and how it is imaged.

- **L1** in-domain style: Mediterranean / volcanic-island peri-urban hills (houses with tiled
  roofs, industrial sheds, vineyards, open-pit quarries), 0.5 m GSD (Pleiades-like), views from
  one pass (along-track stereo), reference-to-source convergence around 30°.
- **L2** another region style: arid highland (flat-roofed compounds with courtyards, terraced
  fields, dry river beds, solar farms, quarries), 0.5 m GSD, views from different dates, weak
  convergence 15–20°.
- **L3** another sensor GSD (0.3 m, WorldView-3-like), dense city (towers up to ~80 m, street
  grid, rivers, parking lots), strongly oblique views from different dates, convergence ~40°.
- **L4** a three-line camera (2.5 m GSD, ALOS-PRISM / ZY-3-like): a nadir reference with fore and
  aft views about 22° away on one pass, over mountain valleys with up to ~500 m of relief in a tile.
- **L5** the spread between them: 1 m GSD, views from different dates at any convergence from 10°
  to 45°, rugged arid uplands.

Datum convention (DESIGN.md §5): the RPC frame differs from the truth frame by a random height
offset per tile, zero-mean (``datum_systematic_m`` = 0 on every tier), the vendor bias that
ground control fixes. No image can reveal a fixed offset, so a tier has none: a model trained
here returns heights in the frame its RPCs define. (``georay synth --datum-offset-m`` still
sets one, to imitate a benchmark whose truth sits a constant away from its RPCs.)

Seeds below 9000 are for training and tuning; seeds 9000 and up are held out for evaluation.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from georay.errors import BadInput

#: First held-out seed: seeds ≥ this are for evaluation only.
HELD_OUT_SEED = 9000
#: Seeds are below 2^31 (numpy and torch generators take them as 32-bit integers).
MAX_SEED = 2 ** 31 - 1
#: Most seeds one range may name: a typo (8000-80000) is refused before any work starts.
MAX_SEEDS_PER_RANGE = 100_000


@dataclass(frozen=True)
class Region:
    """A place a tile can lie: centre (lon, lat) degrees, jitter (deg), ellipsoidal base height
    and how rugged its terrain is relative to the tier's style."""

    name: str
    lon: float
    lat: float
    jitter_deg: float
    base_h_m: tuple[float, float]  #: range of the terrain's base height above the ellipsoid (m)
    relief_scale: float = 1.0  #: multiplies the style's large-scale relief and regional slope


@dataclass(frozen=True)
class Tier:
    """Imaging and scene parameters of one tier.

    Attributes:
        name: ``L1`` … ``L5``.
        style: scene style (``periurban``, ``arid``, ``city``).
        regions: where tiles are drawn from.
        gsd_m: nadir ground sample distance (m).
        altitude_m: orbit altitude range (m).
        ref_off_nadir_deg: off-nadir range of the reference view (view 0).
        max_off_nadir_deg: largest off-nadir of any view.
        convergence_deg: range of the convergence angle between the reference and each other view.
        same_pass: all views from one orbit pass (along-track stereo) rather than different dates.
        max_building_m: tallest building (m).
        datum_systematic_m: a fixed RPC-frame minus truth-frame height offset (m): 0 on every tier
            (see the module docstring; no image can reveal it).
        datum_random_m: standard deviation of the zero-mean random offset of each tile (m).
    """

    name: str
    style: str
    regions: tuple[Region, ...]
    gsd_m: float
    altitude_m: tuple[float, float]
    ref_off_nadir_deg: tuple[float, float]
    max_off_nadir_deg: float
    convergence_deg: tuple[float, float]
    same_pass: bool
    max_building_m: float
    datum_systematic_m: float
    datum_random_m: float


TIERS: dict[str, Tier] = {
    "L1": Tier(
        name="L1", style="periurban",
        regions=(
            Region("montpellier-fr", 3.86, 43.62, 0.06, (95.0, 160.0)),
            Region("marseille-hinterland-fr", 5.45, 43.36, 0.06, (150.0, 350.0)),
            Region("saint-paul-reunion", 55.33, -21.03, 0.03, (350.0, 800.0), relief_scale=2.2),
            Region("catania-it", 15.03, 37.56, 0.05, (150.0, 420.0), relief_scale=1.4),
        ),
        gsd_m=0.5, altitude_m=(675e3, 694e3), ref_off_nadir_deg=(2.0, 12.0), max_off_nadir_deg=30.0,
        convergence_deg=(27.0, 33.0), same_pass=True, max_building_m=22.0,
        datum_systematic_m=0.0, datum_random_m=0.3,
    ),
    "L2": Tier(
        name="L2", style="arid",
        regions=(
            Region("calama-cl", -68.92, -22.46, 0.05, (2270.0, 2500.0), relief_scale=1.3),
            Region("tucson-us", -110.95, 32.22, 0.08, (720.0, 950.0)),
            Region("isfahan-ir", 51.66, 32.65, 0.08, (1540.0, 1640.0)),
            Region("ouarzazate-ma", -6.91, 30.92, 0.06, (1130.0, 1300.0)),
        ),
        gsd_m=0.5, altitude_m=(600e3, 700e3), ref_off_nadir_deg=(0.0, 15.0), max_off_nadir_deg=25.0,
        convergence_deg=(15.0, 20.0), same_pass=False, max_building_m=12.0,
        datum_systematic_m=0.0, datum_random_m=0.3,
    ),
    "L3": Tier(
        name="L3", style="city",
        regions=(
            Region("jacksonville-us", -81.66, 30.33, 0.02, (-27.0, -18.0)),
            Region("buenos-aires-ar", -58.40, -34.60, 0.03, (17.0, 35.0)),
            Region("omaha-us", -95.94, 41.26, 0.03, (270.0, 310.0)),
            Region("tokyo-jp", 139.74, 35.68, 0.03, (40.0, 70.0)),
        ),
        gsd_m=0.3, altitude_m=(610e3, 625e3), ref_off_nadir_deg=(12.0, 24.0), max_off_nadir_deg=34.0,
        convergence_deg=(37.0, 43.0), same_pass=False, max_building_m=80.0,
        datum_systematic_m=0.0, datum_random_m=0.3,
    ),
    "L4": Tier(
        name="L4", style="periurban",
        regions=(
            Region("grenoble-fr", 5.72, 45.19, 0.05, (300.0, 900.0), relief_scale=6.0),
            Region("mendoza-ar", -68.85, -32.89, 0.06, (800.0, 1400.0), relief_scale=4.0),
            Region("kathmandu-np", 85.32, 27.71, 0.05, (1300.0, 1900.0), relief_scale=5.0),
            Region("granada-es", -3.60, 37.18, 0.05, (700.0, 1200.0), relief_scale=3.5),
        ),
        gsd_m=2.5, altitude_m=(500e3, 700e3), ref_off_nadir_deg=(0.0, 3.0), max_off_nadir_deg=27.0,
        convergence_deg=(21.0, 25.0), same_pass=True, max_building_m=18.0,
        datum_systematic_m=0.0, datum_random_m=0.3,
    ),
    "L5": Tier(
        name="L5", style="arid",
        regions=(
            Region("flagstaff-us", -111.65, 35.20, 0.08, (2000.0, 2300.0), relief_scale=2.0),
            Region("erzurum-tr", 41.27, 39.90, 0.06, (1800.0, 2100.0), relief_scale=1.5),
            Region("la-paz-bo", -68.12, -16.50, 0.04, (3500.0, 3900.0), relief_scale=2.5),
            Region("kerman-ir", 57.08, 30.28, 0.08, (1700.0, 1900.0), relief_scale=1.2),
        ),
        gsd_m=1.0, altitude_m=(600e3, 700e3), ref_off_nadir_deg=(0.0, 15.0), max_off_nadir_deg=36.0,
        convergence_deg=(10.0, 45.0), same_pass=False, max_building_m=12.0,
        datum_systematic_m=0.0, datum_random_m=0.3,
    ),
}


def get_tier(name: str) -> Tier:
    """The tier called ``name``; :class:`BadInput` naming ``--tier`` if there is none."""
    tier = TIERS.get(str(name).upper()) if isinstance(name, str) else None
    if tier is None:
        raise BadInput(f"--tier {name!r} is not a tier: choose one of {', '.join(TIERS)}")
    return tier


def check_seed(seed) -> int:
    """A non-negative integer seed; :class:`BadInput` naming ``--seed`` otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, (int,)) and not (hasattr(seed, "__index__")):
        raise BadInput(f"--seed {seed!r} is not an integer")
    seed = int(seed)
    if seed < 0 or seed >= 2 ** 31:
        raise BadInput(f"--seed {seed} is out of range: use 0 ≤ seed < 2^31 (seeds ≥ {HELD_OUT_SEED} are held out)")
    return seed


def seed_range(text, held_out: bool | None = None, option: str = "--seeds") -> list[int]:
    """The seeds of an inclusive range ``A-B`` (or one seed ``A``), the one parser of seed ranges.

    Args:
        text: ``"8000-8015"`` or ``"8000"``.
        held_out: True: every seed must be held out (≥ :data:`HELD_OUT_SEED`), for evaluation;
            False: every seed must be below it, for training, calibration and model choice;
            None: either side.
        option: the option named in the messages.

    Raises:
        BadInput: not ``A`` or ``A-B`` with 0 ≤ A ≤ B < 2^31, more than
            :data:`MAX_SEEDS_PER_RANGE` seeds, or a seed on the wrong side of the held-out line.
    """
    match = re.fullmatch(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?", str(text))
    if match is None:
        raise BadInput(f"{option} {text!r} is not a seed range: write A-B (inclusive, A <= B) or one seed A")
    a = int(match[1])
    b = int(match[2] or a)
    if b < a:
        raise BadInput(f"{option} {text!r}: the range runs backwards; write the smaller seed first ({b}-{a})")
    if b > MAX_SEED:
        raise BadInput(f"{option} {text!r}: seeds must be below 2^31")
    if b - a + 1 > MAX_SEEDS_PER_RANGE:
        raise BadInput(f"{option} {text!r}: {b - a + 1} seeds is more than {MAX_SEEDS_PER_RANGE} in one run")
    if held_out is True and a < HELD_OUT_SEED:
        raise BadInput(f"{option} {text}: evaluation uses held-out seeds only (>= {HELD_OUT_SEED})")
    if held_out is False and b >= HELD_OUT_SEED:
        raise BadInput(f"{option} {text}: seeds >= {HELD_OUT_SEED} are held out for evaluation and never used "
                       "to fit or choose")
    return list(range(a, b + 1))
