"""The ground users (spec §1): placed uniformly in the cluster disk, each walking at random and
mirrored at the disk's rim."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uavbs.sim.streams import StepDraws


class UserOffsets(NamedTuple):
    """The users after their move, relative to the cluster centre, [B, K]."""

    rel_x: np.ndarray  # m
    rel_y: np.ndarray
    r_center: np.ndarray  # distance to the centre (m)


def users_in_disk(
    center: np.ndarray, radius: float, u_radius: np.ndarray, u_angle: np.ndarray
) -> np.ndarray:
    """Users uniform in the disk from two U[0, 1) draws per user: radius R·√u₁, angle 2π·u₂; [..., K, 2]."""
    rad, ang = radius * np.sqrt(u_radius), 2 * math.pi * u_angle
    return np.asarray(center) + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)


def move_users(
    users: np.ndarray, inside: np.ndarray, center: np.ndarray, radius: float, draws: StepDraws
) -> UserOffsets:
    """Each user [B, K, 2] takes its step (`draws.user_dx`, `user_dy`); one that was inside the disk
    and leaves it is mirrored at the rim, r → 2R − r (a user placed outside walks freely until it
    enters). Updates `users` and `inside` [B, K] in place."""
    cx, cy = center[:, 0:1], center[:, 1:2]
    rel_x = users[..., 0] - cx
    rel_y = users[..., 1] - cy
    rel_x += draws.user_dx
    rel_y += draws.user_dy
    r_sq = rel_x * rel_x
    r_sq += rel_y * rel_y
    r_center = np.sqrt(r_sq)
    crossed = r_center > radius
    crossed &= inside
    # the mirror as a scale of every position, (2R − r)/r where crossed and 1 elsewhere:
    # cheaper than indexing the few that crossed
    scale = 2 * radius - r_center
    np.maximum(scale, 0.0, out=scale)
    scale /= np.maximum(r_center, 1e-300)
    scale -= 1.0
    scale *= crossed
    scale += 1.0
    rel_x *= scale
    rel_y *= scale
    r_center *= scale
    inside |= r_center <= radius
    np.add(rel_x, cx, out=users[..., 0])
    np.add(rel_y, cy, out=users[..., 1])
    return UserOffsets(rel_x, rel_y, r_center)
