"""A tare that knows the friction state: it removes model offset, not stiction.

A tare zeroes the estimate at a pose in free space, as one zeroes a force sensor. Without a
force sensor, what each joint's external torque estimate τ̂ext,j reads there is

    r_j = m_j + f_j,

a model offset m_j (mass and inertia errors, a sensor zero, a preload: what a tare should
remove) plus the friction f_j that the joint holds and the model cannot see. The held friction
is anywhere within the joint's band |f_j| ≤ b_j (its breakaway on a stuck joint; the model's
kinetic-friction uncertainty on a sliding one), and the next motion changes it. A plain tare
subtracts all of r_j and so keeps f_j as a new offset: at some poses that doubles the error.

This tare subtracts only what friction cannot explain, per joint (a soft threshold):

    δ_j = sign(r_j) · max(|r_j| − b_j, 0)  (N·m).

If the true friction lies within the band, δ_j has the sign of m_j and |δ_j| ≤ |m_j|, so the
joint's offset after the tare, |m_j − δ_j|, is never larger than before: a tare cannot make
a joint's offset worse. The price: an offset smaller than the band stays. Averaging while the
joints slide (a slow motion during the tare window) narrows the band from the breakaway to the
kinetic-friction uncertainty, and the tare removes more.

A joint counts as sliding over the window when at least ``SLIDING_SHARE`` of its samples move
faster than its sliding speed (a few times the friction model's smoothing velocity).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

SLIDING_SHARE = 0.9  # share of the window's samples a joint must slide in to count as sliding


def friction_bands_nm(sliding: NDArray[np.bool_], stuck_band_nm: NDArray[np.float64], sliding_band_nm: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each joint's friction band over the tare window (N·m): ``sliding_band_nm`` where the joint
    slid, ``stuck_band_nm`` where it did not."""
    return np.where(sliding, sliding_band_nm, stuck_band_nm)


def tare_offset_nm(mean_residual_nm: NDArray[np.float64], band_nm: NDArray[np.float64]) -> NDArray[np.float64]:
    """The per-joint offset a tare removes (N·m): the mean residual over the window beyond each
    joint's friction band, sign(r)·max(|r| − b, 0). A band of 0 gives the plain tare (all of r)."""
    r = np.asarray(mean_residual_nm, dtype=float)
    return np.sign(r) * np.maximum(np.abs(r) - np.asarray(band_nm, dtype=float), 0.0)


def sliding_joints(dq_window_rad_s: NDArray[np.float64], sliding_speed_rad_s: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which joints slid over a window of joint speeds ((N, n), rad/s): at least ``SLIDING_SHARE``
    of the samples at or above each joint's sliding speed."""
    dq = np.atleast_2d(np.asarray(dq_window_rad_s, dtype=float))
    moving = np.abs(dq) >= np.asarray(sliding_speed_rad_s, dtype=float)
    return sliding_from_counts(moving.sum(axis=0), dq.shape[0])


def sliding_from_counts(moving_samples: NDArray[np.float64], n_samples: int) -> NDArray[np.bool_]:
    """Which joints slid, from how many of the window's ``n_samples`` each moved in."""
    return np.asarray(np.asarray(moving_samples, dtype=float) >= SLIDING_SHARE * max(1, int(n_samples)))
