"""Acquisition planning: orbits, times and pointing of the views of a tile, and the sun.

Views of a same-pass tier (L1) come from one orbit, seconds apart (along-track stereo of an agile
satellite); views of a multi-date tier come from different orbits and days. In both cases the
angles are drawn from the tier's ranges: the reference view's off-nadir, then the convergence
angle between the reference and each other view, rejecting draws that exceed the tier's largest
off-nadir. Sun-synchronous descending orbits (inclination 97.8°) are imaged near 10:30 local
solar time.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from georay.synth.sensor import (
    Orbit,
    PushbroomCamera,
    convergence_deg,
    enu_basis,
    geodetic_to_ecef,
    view_angles,
)
from georay.synth.tiers import Tier

INCLINATION_DEG = 97.8
LOCAL_SOLAR_TIME_H = 10.5


@dataclass(frozen=True)
class ViewPlan:
    """One planned acquisition: its rigorous camera, UTC time and sun direction."""

    camera: PushbroomCamera
    time_utc: dt.datetime
    sun_azimuth_deg: float
    sun_elevation_deg: float
    angles: dict


def sun_position(lon: float, lat: float, when: dt.datetime) -> tuple[float, float]:
    """Sun (azimuth clockwise from north, elevation) in degrees at (lon, lat) and UTC ``when``.

    NOAA's low-precision solar position (≈0.1°), enough for shading.
    """
    doy = when.timetuple().tm_yday
    hour = when.hour + when.minute / 60 + when.second / 3600
    g = 2 * np.pi / 365.0 * (doy - 1 + (hour - 12) / 24)
    eqt = 229.18 * (0.000075 + 0.001868 * np.cos(g) - 0.032077 * np.sin(g) - 0.014615 * np.cos(2 * g)
                    - 0.040849 * np.sin(2 * g))
    decl = (0.006918 - 0.399912 * np.cos(g) + 0.070257 * np.sin(g) - 0.006758 * np.cos(2 * g)
            + 0.000907 * np.sin(2 * g) - 0.002697 * np.cos(3 * g) + 0.00148 * np.sin(3 * g))
    tst = hour * 60 + eqt + 4 * lon
    ha = np.radians(tst / 4 - 180)
    la = np.radians(lat)
    cos_zen = np.sin(la) * np.sin(decl) + np.cos(la) * np.cos(decl) * np.cos(ha)
    zen = np.arccos(np.clip(cos_zen, -1, 1))
    az = np.degrees(np.arctan2(np.sin(ha), np.cos(ha) * np.sin(la) - np.tan(decl) * np.cos(la))) + 180.0
    return float(az % 360.0), float(90.0 - np.degrees(zen))


def _descending_heading(lat: float) -> float:
    """Ground-track heading (deg from north) of a descending sun-synchronous pass at ``lat``."""
    s = np.cos(np.radians(INCLINATION_DEG)) / np.cos(np.radians(lat))
    return 180.0 - float(np.degrees(np.arcsin(np.clip(s, -1, 1))))


def _satellite_along(target: np.ndarray, los: np.ndarray, radius_m: float) -> np.ndarray:
    """The point at distance ``radius_m`` from the Earth's centre on the ray target + s·los, s > 0."""
    b = target @ los
    s = -b + np.sqrt(b * b - target @ target + radius_m ** 2)
    return target + s * los


def _los(lon, lat, zenith_deg, azimuth_deg) -> np.ndarray:
    e, n, u = enu_basis(lon, lat)
    z, a = np.radians(zenith_deg), np.radians(azimuth_deg)
    return np.sin(z) * np.sin(a) * e + np.sin(z) * np.cos(a) * n + np.cos(z) * u


def _zenith_for_off_nadir(off_nadir_deg: float, radius_m: float, target_r: float) -> float:
    return float(np.degrees(np.arcsin(np.clip(radius_m / target_r * np.sin(np.radians(off_nadir_deg)), -1, 1))))


def _acquisition_date(rng: np.random.Generator, lon: float, lat: float) -> dt.datetime:
    """A UTC time near 10:30 local solar time on a day when the sun stands at least 28° high."""
    for _ in range(400):
        year = int(rng.integers(2016, 2024))
        day = int(rng.integers(0, 365))
        minutes = LOCAL_SOLAR_TIME_H * 60 + rng.uniform(-20, 20) - 4 * lon
        when = dt.datetime(year, 1, 1, tzinfo=dt.timezone.utc) + dt.timedelta(days=day, minutes=float(minutes))
        when = when.replace(microsecond=0)
        if sun_position(lon, lat, when)[1] >= 28.0:
            return when
    raise RuntimeError("no acquisition date with the sun above 28° (latitude too high)")


def plan_views(tier: Tier, rng: np.random.Generator, lon: float, lat: float, h: float,
               size_px: int, n_views: int) -> list[ViewPlan]:
    """Plan ``n_views`` acquisitions of the ground point (lon, lat, h) for a tier.

    Args:
        tier: imaging parameters (GSD, altitude, angle ranges, same pass or not).
        rng: the tile's random generator.
        lon, lat: target in degrees; h: its height (m above the ellipsoid).
        size_px: image width and height (px).
        n_views: number of views (≥ 2); view 0 is the reference.

    Returns:
        The plans, view 0 first.
    """
    target = geodetic_to_ecef(lon, lat, h)
    target_r = float(np.linalg.norm(target))
    heading = _descending_heading(lat)
    when0 = _acquisition_date(rng, lon, lat)
    for _attempt in range(500):
        alt = rng.uniform(*tier.altitude_m)
        radius = target_r - h + alt
        ifov = tier.gsd_m / alt
        off0 = rng.uniform(*tier.ref_off_nadir_deg)
        az0 = rng.uniform(0.0, 360.0)
        los0 = _los(lon, lat, _zenith_for_off_nadir(off0, radius, target_r), az0)
        sat0 = _satellite_along(target, los0, radius)
        orbit0 = Orbit.through(sat0, heading)
        plans = [(orbit0, 0.0, ifov, when0)]
        first_side = 1.0 if rng.uniform() < 0.5 else -1.0
        ok = True
        for k in range(1, n_views):
            gamma = rng.uniform(*tier.convergence_deg)
            if tier.same_pass:
                side = first_side if k % 2 == 1 else -first_side  # tri-stereo: before and after

                def conv(t, gamma=gamma, orbit=orbit0, sat=sat0):
                    return convergence_deg(orbit.position(t), sat, target) - gamma

                t_end = side * 240.0
                if conv(t_end) < 0:
                    ok = False
                    break
                tk = brentq(conv, 0.0, t_end, xtol=1e-9)
                plans.append((orbit0, float(tk), ifov, when0 + dt.timedelta(seconds=float(tk))))
            else:
                psi = rng.uniform(0.0, 2 * np.pi)
                p1 = np.cross(los0, [0.0, 0.0, 1.0])
                p1 /= np.linalg.norm(p1)
                p2 = np.cross(los0, p1)
                w = np.cos(psi) * p1 + np.sin(psi) * p2
                g = np.radians(gamma)
                los_k = np.cos(g) * los0 + np.sin(g) * w
                alt_k = rng.uniform(*tier.altitude_m)
                radius_k = target_r - h + alt_k
                sat_k = _satellite_along(target, los_k, radius_k)
                days = int(rng.integers(3, 60)) * (1 if rng.uniform() < 0.5 else -1)
                minutes = float(rng.uniform(-20, 20))
                when_k = (when0 + dt.timedelta(days=days, minutes=minutes)).replace(microsecond=0)
                plans.append((Orbit.through(sat_k, heading), 0.0, tier.gsd_m / alt_k, when_k))
        if not ok:
            continue
        views = []
        for orbit, tc, ifv, when in plans:
            cam = PushbroomCamera.pointing_at(orbit, tc, target, ifv, size_px, size_px)
            angles = view_angles(cam, target)
            if angles["off_nadir_deg"] > tier.max_off_nadir_deg:
                ok = False
                break
            az, el = sun_position(lon, lat, when)
            if el < 20.0:
                ok = False
                break
            views.append(ViewPlan(cam, when, az, el, angles))
        if ok:
            return views
    raise RuntimeError(f"could not plan {n_views} views for tier {tier.name} within its angle ranges")
