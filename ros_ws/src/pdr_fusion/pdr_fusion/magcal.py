"""Residual hard-iron offset of the magnetometer, observed with the gyro.

A phone's magnetometer reads m = B_b + h + n: the Earth's (or the building's) field B_b in
the body frame, a body-fixed offset h (hard iron: the phone's own magnetised parts), and
noise. The operating system subtracts its own estimate of h ("calibrated" magnetometer),
but learns it wherever the phone happens to be, e.g. inside a magnetic disturbance; the
residual (several uT, against a horizontal Earth field of ~20 uT) turns the magnetic
heading by up to 15 deg as a function of the heading itself, and no norm or dip test
sees it, because it is there everywhere.

While the field is constant in the world, the gyro tells how it must move in the body
frame: with Q the rotation of world-fixed vectors from body frame t1 to body frame t2
(integrated from the gyro), B_b(t2) = Q B_b(t1), hence

    z = m2 - Q m1 = (I - Q) h + v                                                    (1)

(the integrated, discrete form of Troni and Whitcomb's gyro-aided magnetometer bias
estimation). It is linear in h, observable in the two directions normal to the rotation
axis as soon as the phone turns, and needs neither the heading nor the field's magnitude.
`RotationPairs` integrates the gyro and hands out consecutive, non-overlapping pairs
`window_s` apart; the heading filter (`heading.py`) carries h in its state and uses (1)
as a 3-D measurement with R = 2 sigma_pair^2 I (sensor noise plus the field's change over
the metre or so walked in between).

`field_heading_jacobian` gives d psi_mag / d field, which couples h to the magnetometer
heading in the same filter.

Pure Python floats per gyro sample; numpy once per pair."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]


def rotmat(q: tuple[float, float, float, float]) -> FloatArray:
    """Rotation matrix (body -> reference) of the unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class RotationPairs:
    """Gyro-integrated body orientation and magnetometer sample pairs for equation (1)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._q = (1.0, 0.0, 0.0, 0.0)  # body -> an arbitrary fixed reference
        self._start: tuple[float, FloatArray, FloatArray] | None = None  # (t, m, R)
        self.has_gyro = False

    def gyro(self, dt_s: float, w: Vec3) -> None:
        """One gyro sample: q <- q (x) [cos(th/2), sin(th/2) w/|w|], th = |w| dt."""
        self.has_gyro = True
        wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        th = wn * dt_s
        if th < 1e-12:
            return
        s = math.sin(0.5 * th) / wn
        bw, bx, by, bz = math.cos(0.5 * th), w[0] * s, w[1] * s, w[2] * s
        aw, ax, ay, az = self._q
        qw = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._q = (qw / n, qx / n, qy / n, qz / n)

    def pair(self, t_s: float, m_ut: Vec3) -> tuple[FloatArray, FloatArray] | None:
        """One magnetometer sample (uT, as the phone reports it). When it closes a pair:
        (z, I - Q) of equation (1); else None. A gap (> 3 windows) restarts the pair."""
        if not self.has_gyro:
            return None
        m = np.array(m_ut, dtype=float)
        st = self._start
        if st is None or t_s < st[0] or t_s - st[0] > 3.0 * self.window_s:
            self._start = (t_s, m, rotmat(self._q))
            return None
        if t_s - st[0] < self.window_s:
            return None
        r2 = rotmat(self._q)
        self._start = (t_s, m, r2)
        q = r2.T @ st[2]  # world-fixed vector: body t1 -> body t2
        return m - q @ st[1], np.eye(3) - q


def field_heading_jacobian(field_ut: Vec3, up_b: Vec3) -> FloatArray | None:
    """d psi_mag / d field (rad/uT, 1x3) of the tilt-compensated heading (`mag_heading`):
    e_b' / |n_h|, with n_h the field's horizontal part and e_b = n_h/|n_h| x u magnetic
    east in the body frame (a field change towards east turns the perceived north
    clockwise, so every azimuth counted from east grows). None if the field is vertical."""
    f = np.asarray(field_ut, dtype=float)
    u = np.asarray(up_b, dtype=float)
    nh = f - float(f @ u) * u
    hn = float(np.linalg.norm(nh))
    if hn < 1e-9:
        return None
    return np.asarray(np.cross(nh / hn, u) / hn)
