"""Rigorous pushbroom sensor: a circular orbit, one perspective centre and one time per image row.

Frames and conventions:

- ECEF (EPSG:4978) metres for positions and directions; geodetic (lon, lat) degrees and h metres
  above the WGS84 ellipsoid (EPSG:4979) for ground points, converted with pyproj.
- The orbit is Keplerian and circular in an inertial frame that coincides with ECEF at the orbit
  epoch (t = 0); the Earth turns under it, so ECEF(t) = R_z(−ω_E t) · inertial(t).
- The camera holds a fixed attitude in the orbital frame (along-track a, cross-track c = n × a,
  nadir n): its boresight z, its row axis y (the along-track direction, rows grow with time) and
  its detector axis x = y × z (columns). A descending pass thus gives images with columns to the
  east and rows to the south, roughly north-up, as vendors deliver sensor-geometry products.
- Image points are (col, row) in GDAL's convention (top-left pixel centre at (0.5, 0.5)).
  Row r is exposed at time ``t_centre_s + (r − height / 2) · line_period_s``; column c looks along
  z + (c − width / 2) · ifov · x.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

GM_EARTH = 3.986004418e14  #: m³/s²
OMEGA_EARTH = 7.2921150e-5  #: rad/s, Earth rotation rate


@functools.lru_cache(maxsize=2)
def _transformer(src: str, dst: str):
    from pyproj import Transformer

    return Transformer.from_crs(src, dst, always_xy=True)


def geodetic_to_ecef(lon, lat, h) -> np.ndarray:
    """(lon, lat) degrees, h metres above the ellipsoid → [..., 3] ECEF metres."""
    lon, lat, h = np.broadcast_arrays(*(np.asarray(v, float) for v in (lon, lat, h)))
    x, y, z = _transformer("EPSG:4979", "EPSG:4978").transform(lon, lat, h)
    return np.stack([np.asarray(x), np.asarray(y), np.asarray(z)], axis=-1)


def ecef_to_geodetic(p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[..., 3] ECEF metres → (lon, lat) degrees, h metres above the WGS84 ellipsoid."""
    p = np.asarray(p, float)
    lon, lat, h = _transformer("EPSG:4978", "EPSG:4979").transform(p[..., 0], p[..., 1], p[..., 2])
    return np.asarray(lon), np.asarray(lat), np.asarray(h)


def enu_basis(lon, lat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local geodetic east, north, up unit vectors ([..., 3] ECEF) at (lon, lat) degrees."""
    lo, la = np.radians(np.asarray(lon, float)), np.radians(np.asarray(lat, float))
    so, co, sa, ca = np.sin(lo), np.cos(lo), np.sin(la), np.cos(la)
    east = np.stack([-so, co, np.zeros_like(so)], -1)
    north = np.stack([-sa * co, -sa * so, ca], -1)
    up = np.stack([ca * co, ca * so, sa], -1)
    return east, north, up


def _rot_z(angle, v):
    """Rotate [..., 3] vectors ``v`` by ``angle`` rad ([...] or scalar) about the z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


@dataclass(frozen=True)
class Orbit:
    """Circular orbit: radius and the inertial unit vectors of position and motion at t = 0.

    Attributes:
        radius_m: orbit radius from the Earth's centre (m).
        e1: unit position vector at the epoch (ECEF = inertial at t = 0).
        e2: unit vector of the direction of motion at the epoch (⟂ e1).
    """

    radius_m: float
    e1: tuple[float, float, float]
    e2: tuple[float, float, float]

    @property
    def mean_motion(self) -> float:
        """Angular rate of the satellite on its orbit (rad/s)."""
        return float(np.sqrt(GM_EARTH / self.radius_m ** 3))

    def _inertial(self, t):
        a = self.mean_motion * np.asarray(t, float)[..., None]
        e1, e2 = np.asarray(self.e1), np.asarray(self.e2)
        pos = np.cos(a) * e1 + np.sin(a) * e2
        along = -np.sin(a) * e1 + np.cos(a) * e2
        return pos, along

    def position(self, t) -> np.ndarray:
        """ECEF position [..., 3] (m) at times ``t`` [...] (s from the epoch)."""
        pos, _ = self._inertial(t)
        return _rot_z(-OMEGA_EARTH * np.asarray(t, float), self.radius_m * pos)

    def orbital_frame(self, t) -> np.ndarray:
        """[..., 3, 3] ECEF columns (along-track a, cross-track c = n × a, nadir n) at times t."""
        pos, along = self._inertial(t)
        nadir = -pos
        cross = np.cross(nadir, along)
        t = np.asarray(t, float)
        cols = [_rot_z(-OMEGA_EARTH * t, v) for v in (along, cross, nadir)]
        return np.stack(cols, axis=-1)

    @classmethod
    def through(cls, sat_ecef, heading_deg: float) -> Orbit:
        """The orbit through ECEF point ``sat_ecef`` at the epoch, moving along ``heading_deg``
        (clockwise from north, spherical local frame of the sub-satellite point)."""
        s = np.asarray(sat_ecef, float)
        r = float(np.linalg.norm(s))
        e1 = s / r
        east = np.cross([0.0, 0.0, 1.0], e1)
        east /= np.linalg.norm(east)
        north = np.cross(e1, east)
        hd = np.radians(heading_deg)
        e2 = np.cos(hd) * north + np.sin(hd) * east
        return cls(r, tuple(e1.tolist()), tuple(e2.tolist()))

    def to_dict(self) -> dict:
        return {"radius_m": self.radius_m, "e1": list(self.e1), "e2": list(self.e2)}

    @classmethod
    def from_dict(cls, d: dict) -> Orbit:
        return cls(float(d["radius_m"]), tuple(d["e1"]), tuple(d["e2"]))


@dataclass(frozen=True)
class PushbroomCamera:
    """A linear-array (pushbroom) camera on a circular orbit with a fixed orbital-frame attitude.

    Attributes:
        orbit: the satellite's orbit.
        t_centre_s: exposure time of the image's centre (row = height / 2), s from the orbit epoch.
        line_period_s: time between two rows (s).
        ifov_rad: angular size of one detector (rad).
        width, height: image size (px).
        attitude: 3×3 rows (x, y, z camera axes) expressed in the orbital basis (a, c, n).
    """

    orbit: Orbit
    t_centre_s: float
    line_period_s: float
    ifov_rad: float
    width: int
    height: int
    attitude: tuple

    # ------------------------------------------------------------------ construction
    @classmethod
    def pointing_at(cls, orbit: Orbit, t_centre_s: float, target_ecef, ifov_rad: float,
                    width: int, height: int, line_period_s: float = 1e-4) -> PushbroomCamera:
        """A camera whose centre pixel at ``t_centre_s`` looks at ``target_ecef``; rows keep the
        along-track direction. The line period is then set so that a pixel is square on the
        ground at the centre (as agile satellites slow their scan)."""
        s0 = orbit.position(t_centre_s)
        b = np.asarray(target_ecef, float) - s0
        b /= np.linalg.norm(b)
        frame = orbit.orbital_frame(t_centre_s)  # columns a, c, n (ECEF)
        z = frame.T @ b
        y = np.array([1.0, 0.0, 0.0]) - z[0] * z
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        att = tuple(tuple(float(v) for v in r) for r in (x, y, z))
        cam = cls(orbit, float(t_centre_s), float(line_period_s), float(ifov_rad), int(width), int(height), att)
        return cam._with_square_pixels(target_ecef)

    def _with_square_pixels(self, target_ecef) -> PushbroomCamera:
        _, _, h = ecef_to_geodetic(np.asarray(target_ecef, float))
        c0, r0, d = self.width / 2, self.height / 2, 20.0
        lon, lat = self.localize(np.array([c0 - d, c0 + d, c0, c0]), np.array([r0, r0, r0 - d, r0 + d]),
                                 np.full(4, float(h)))
        p = geodetic_to_ecef(lon, lat, np.full(4, float(h)))
        gsd_col = np.linalg.norm(p[1] - p[0]) / (2 * d)
        gsd_row = np.linalg.norm(p[3] - p[2]) / (2 * d)
        return self._replace(line_period_s=self.line_period_s * gsd_col / gsd_row)

    def _replace(self, **kw) -> PushbroomCamera:
        import dataclasses

        return dataclasses.replace(self, **kw)

    # ------------------------------------------------------------------ geometry
    def _axes(self, t) -> np.ndarray:
        """[..., 3, 3] rows x, y, z of the camera in ECEF at times t."""
        frame = self.orbital_frame_cached(t)
        att = np.asarray(self.attitude)
        return np.einsum("ij,...kj->...ik", att, frame)

    def orbital_frame_cached(self, t):
        return self.orbit.orbital_frame(t)

    def row_time(self, row) -> np.ndarray:
        """Exposure time (s from the orbit epoch) of continuous row coordinate ``row``."""
        return self.t_centre_s + (np.asarray(row, float) - self.height / 2) * self.line_period_s

    def line_of_sight(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Perspective centre and unit viewing direction of image points.

        Args:
            col, row: [...] image coordinates (GDAL convention, px).

        Returns:
            (centre [..., 3] ECEF m, direction [..., 3] unit ECEF vector pointing to the ground).
        """
        col, row = np.broadcast_arrays(np.asarray(col, float), np.asarray(row, float))
        t = self.row_time(row)
        axes = self._axes(t)
        u = (col - self.width / 2) * self.ifov_rad
        d = axes[..., 2, :] + u[..., None] * axes[..., 0, :]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return self.orbit.position(t), d

    def localize(self, col, row, h, iterations: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Image points at height h → ground (lon, lat) degrees.

        Args:
            col, row: [...] image coordinates (px, GDAL convention).
            h: [...] metres above the WGS84 ellipsoid.

        Returns:
            (lon, lat) degrees, [...]: where the line of sight crosses the height-h surface.
        """
        col, row, h = np.broadcast_arrays(*(np.asarray(v, float) for v in (col, row, h)))
        s0, d = self.line_of_sight(col, row)
        # a sphere of the mean Earth radius as a start, then Newton on the geodetic height
        r_loc = 6371000.0 + h
        b = np.sum(s0 * d, -1)
        c = np.sum(s0 * s0, -1) - r_loc ** 2
        dist = -b - np.sqrt(np.maximum(b * b - c, 0.0))
        for _ in range(iterations):
            p = s0 + dist[..., None] * d
            lon, lat, hh = ecef_to_geodetic(p)
            _, _, up = enu_basis(lon, lat)
            dist = dist + (hh - h) / (-np.sum(d * up, -1))
        lon, lat, _ = ecef_to_geodetic(s0 + dist[..., None] * d)
        return lon, lat

    def project(self, lon, lat, h, iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Ground points → image (col, row) px, GDAL convention (rigorous model).

        Solves for the exposure time at which the point lies in the plane of the detector line
        (Newton with a numeric derivative), then reads the column from the detector angle.

        Args:
            lon, lat: [...] degrees; h: [...] metres above the WGS84 ellipsoid.
        """
        x = geodetic_to_ecef(lon, lat, h)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        t = np.full(x.shape[0], self.t_centre_s)

        def plane(tt):
            axes = self._axes(tt)
            return np.sum((x - self.orbit.position(tt)) * axes[:, 1, :], -1)

        dt = 1e-3
        for _ in range(iterations):
            f = plane(t)
            df = (plane(t + dt) - f) / dt
            step = f / df
            t = t - step
            if np.all(np.abs(step) < 1e-11):
                break
        axes = self._axes(t)
        p = x - self.orbit.position(t)
        u = np.sum(p * axes[:, 0, :], -1) / np.sum(p * axes[:, 2, :], -1)
        col = self.width / 2 + u / self.ifov_rad
        row = self.height / 2 + (t - self.t_centre_s) / self.line_period_s
        return col.reshape(shape), row.reshape(shape)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        return {"orbit": self.orbit.to_dict(), "t_centre_s": self.t_centre_s,
                "line_period_s": self.line_period_s, "ifov_rad": self.ifov_rad, "width": self.width,
                "height": self.height, "attitude": [list(r) for r in self.attitude]}

    @classmethod
    def from_dict(cls, d: dict) -> PushbroomCamera:
        return cls(Orbit.from_dict(d["orbit"]), float(d["t_centre_s"]), float(d["line_period_s"]),
                   float(d["ifov_rad"]), int(d["width"]), int(d["height"]),
                   tuple(tuple(float(v) for v in r) for r in d["attitude"]))


def view_angles(camera: PushbroomCamera, target_ecef) -> dict:
    """Viewing geometry of a camera's centre line of sight towards ``target_ecef``.

    Returns:
        dict with ``off_nadir_deg`` (at the satellite, from the geodetic nadir),
        ``zenith_deg`` and ``azimuth_deg`` (of the satellite seen from the target, clockwise from
        north), ``altitude_m`` (satellite height above the ellipsoid) and ``slant_range_m``.
    """
    target = np.asarray(target_ecef, float)
    sat = camera.orbit.position(camera.t_centre_s)
    lon, lat, h = ecef_to_geodetic(target)
    e, n, u = enu_basis(lon, lat)
    los = sat - target
    rng_m = float(np.linalg.norm(los))
    los /= rng_m
    zen = float(np.degrees(np.arccos(np.clip(los @ u, -1, 1))))
    az = float(np.degrees(np.arctan2(los @ e, los @ n)) % 360.0)
    slon, slat, salt = ecef_to_geodetic(sat)
    _, _, su = enu_basis(slon, slat)
    off = float(np.degrees(np.arccos(np.clip(-los @ -su, -1, 1))))
    return {"off_nadir_deg": off, "zenith_deg": zen, "azimuth_deg": az, "altitude_m": float(salt),
            "slant_range_m": rng_m}


def convergence_deg(sat_a, sat_b, target_ecef) -> float:
    """Angle (deg) at the ground point between the lines of sight to two satellite positions."""
    t = np.asarray(target_ecef, float)
    a = np.asarray(sat_a, float) - t
    b = np.asarray(sat_b, float) - t
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
