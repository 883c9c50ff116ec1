"""A measurement campaign: the belief filter's RSS profile estimated from flights, not from spec §2.

`env.belief_profile: calibrated` replaces the analytic μ(r, h), s(r, h) of `belief.rss_profile`
with statistics of flown data: before training, a UAV with a known position (the campaign's GPS;
the agent never sees it) hovers for `belief_calibration_steps` slots in all at random points of
the same world, and each slot's mean normalised RSS is binned by its height and its distance to
the cluster centre. So the filter knows only what an operator could measure in the field.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from uavbs.config import EnvConfig, profile_world
from uavbs.sim.belief import PROFILE_HEIGHTS, PROFILE_STEP_M, RssProfile

CALIBRATION_SEED = 7_777_777  # the campaign's own draws, apart from every training seed
CALIBRATION_ENVS = 500
NEIGHBOURS = 400  # samples behind each (r, h) estimate: the nearest in r at that height
HOVER = 10  # slots at each measurement point
CACHE_ENV = "UAVBS_CACHE_DIR"  # where measured profiles are kept (set empty: nowhere)


def campaign_center(cfg: EnvConfig) -> tuple[float, float]:
    """Where the campaign's cluster is, whatever the world's: the default centre, so that one
    profile serves every placement (it measures RSS against the distance to the cluster; from
    there the square holds distances up to ~5 km)."""
    return EnvConfig.model_fields["cluster_center"].default


def measurement_points(cfg: EnvConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] points of the search volume: a distance to the cluster centre uniform in
    [0, r_max], a direction uniform, kept where it falls inside the square (so radii the square
    clips, beyond the nearest corner's, have fewer samples than short ones), and a height uniform
    in the band."""
    center, half = np.asarray(campaign_center(cfg)), cfg.area_half_width
    r_max = float(np.hypot(*(np.abs(center) + half)))
    points = np.empty((0, 2))
    while len(points) < n:
        r, ang = rng.uniform(0, r_max, 2 * n), rng.uniform(0, 2 * np.pi, 2 * n)
        xy = center + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
        points = np.concatenate([points, xy[(np.abs(xy) <= half).all(1)]])
    return np.concatenate([points[:n], rng.uniform(cfg.h_min, cfg.h_max, (n, 1))], 1)


def campaign(cfg: EnvConfig, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, h, y) of `steps` slots: horizontal distance to the cluster centre (m), height (m) and
    the slot's mean normalised RSS. The UAV hovers `HOVER` slots at each of many
    `measurement_points` (fresh users at each), with the world's own channel draws."""
    from uavbs.sim.env import UAVBSVectorEnv  # here, not at the top: env.py imports belief.py

    # hover at a set height, about one cluster: a profile is a function of the distance to it
    fixed = {"action_map": "altitude", "cluster_center": campaign_center(cfg)}
    world = profile_world(cfg).model_copy(update=fixed)  # what the profile's cache key holds
    b = min(CALIBRATION_ENVS, steps)
    env = UAVBSVectorEnv(b, config=world)
    rng = np.random.default_rng(CALIBRATION_SEED)
    rows = -(-steps // b)
    r, h, y = (np.empty((rows, b)) for _ in range(3))
    center = np.asarray(campaign_center(cfg))
    hover = np.zeros((b, 3))
    for t in range(rows):
        if t % HOVER == 0:
            points = measurement_points(cfg, b, rng)
            env.reset(seed=CALIBRATION_SEED + t * b, options={"uav_position": points})
            hover[:, 2] = 2 * (points[:, 2] - cfg.h_min) / (cfg.h_max - cfg.h_min) - 1
        else:
            env.step(hover)
        s = env.state
        r[t] = np.hypot(*(s.uav[:, :2] - center).T)
        h[t], y[t] = s.uav[:, 2], s.rss_hist[:, -1].mean(1)
    return r.ravel()[:steps], h.ravel()[:steps], y.ravel()[:steps]


def fit_profile(
    r: np.ndarray, h: np.ndarray, y: np.ndarray, cfg: EnvConfig, max_radius: float
) -> RssProfile:
    """μ, s on the profile's grid: at each tabulated height (its samples: the nearest tabulated
    height is theirs) and radius, the mean and standard deviation of the `NEIGHBOURS` samples
    nearest in r; beyond the data the last window's values hold."""
    heights = np.linspace(cfg.h_min, cfg.h_max, PROFILE_HEIGHTS)
    radii = np.arange(0.0, max_radius + 2 * PROFILE_STEP_M, PROFILE_STEP_M)
    which = np.rint((h - heights[0]) / (heights[1] - heights[0])).astype(int)
    mean = np.empty((len(heights), len(radii)))
    std = np.empty_like(mean)
    for j in range(len(heights)):
        here = which == j
        order = np.argsort(r[here])
        rj, yj = r[here][order], y[here][order]
        k = min(NEIGHBOURS, len(rj))
        if k < 2:
            raise ValueError(
                f"env.belief_calibration_steps: too few samples at height {heights[j]:.0f} m"
            )
        lo = np.clip(np.searchsorted(rj, radii) - k // 2, 0, len(rj) - k)
        c1 = np.concatenate([[0.0], np.cumsum(yj)])
        c2 = np.concatenate([[0.0], np.cumsum(yj * yj)])
        m = (c1[lo + k] - c1[lo]) / k
        mean[j] = m
        std[j] = np.sqrt(np.maximum((c2[lo + k] - c2[lo]) / k - m * m, 1e-12) * k / (k - 1))
    return RssProfile(heights, mean.astype(np.float32), std.astype(np.float32))


def calibrated_profile(cfg: EnvConfig, max_radius: float) -> RssProfile:
    """The profile of `cfg.belief_calibration_steps` slots of the campaign, measured once per
    machine: kept at `profile_path` and read back, bit for bit, while the world, the steps and
    the code are the same (an unreadable file is measured again). Processes that want the same
    profile at once (a grid's trials starting together) take turns: one measures, the others
    read what it kept."""
    path = profile_path(cfg, max_radius)
    with _measuring(path):
        if path is not None and path.is_file():
            try:
                with np.load(path) as kept:
                    return RssProfile(*(kept[k] for k in RssProfile._fields))
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
                warnings.warn(
                    f"{path}: unreadable ({err}); measuring the profile again", stacklevel=2
                )
        profile = fit_profile(*campaign(cfg, cfg.belief_calibration_steps), cfg, max_radius)
        if path is not None:
            _keep(path, profile)
        return profile


@contextlib.contextmanager
def _measuring(path: Path | None) -> Iterator[None]:
    """Hold an exclusive lock on `path`'s `.lock` file (released when the process dies); nothing
    without a path, a folder that cannot be written or a system without `fcntl`."""
    lock = None
    try:
        import fcntl

        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            lock = open(path.with_suffix(".lock"), "a")  # noqa: SIM115
    except (ImportError, OSError):
        pass  # no lock: at worst two processes measure the same profile
    if lock is None:
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def cache_dir() -> Path | None:
    """Where measured profiles are kept: $UAVBS_CACHE_DIR, else $XDG_CACHE_HOME/uavbs, else
    ~/.cache/uavbs; None (keep none) if UAVBS_CACHE_DIR is set empty."""
    root = os.environ.get(CACHE_ENV)
    if root is None:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or "~/.cache", "uavbs")
    return Path(root).expanduser() if root else None


def profile_path(cfg: EnvConfig, max_radius: float) -> Path | None:
    """The file of the profile `calibrated_profile` measures for `cfg`: named by a hash of the
    world (`profile_world`), the steps, the radius, numpy's version and the code it ran."""
    root = cache_dir()
    if root is None:
        return None
    key = [profile_world(cfg).model_dump_json(), cfg.belief_calibration_steps, max_radius]
    key += [np.__version__, _code_digest()]
    name = hashlib.sha256(json.dumps(key).encode()).hexdigest()[:32]
    return root / "profiles" / f"{name}.npz"


@functools.cache
def _code_digest() -> str:
    """A hash of the sources a campaign's numbers come from (this package's sim modules and the
    config), so that an edit to any of them measures afresh."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for src in sorted([*here.glob("*.py"), here.parent / "config.py"]):
        h.update(src.name.encode() + b"\0" + src.read_bytes())
    return h.hexdigest()


def _keep(path: Path, profile: RssProfile) -> None:
    """Write `profile` to `path` through a temporary name (a reader never sees half a file); a
    folder that cannot be written costs only the cache."""
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            np.savez(f, **profile._asdict())
        os.replace(tmp, path)
    except OSError as err:
        warnings.warn(f"{path}: not kept ({err}); the next process measures it again", stacklevel=3)
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
