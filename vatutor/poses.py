"""Named poses, motion generators with joint limits, and the lectures' pose splits.

Poses are axis-angle per joint, (B, J, 3), in the body model's convention:
each joint rotates in its parent's frame, about axes that are the world axes
at rest (X to the body's left, Y up, Z forward). Angle signs used below:

- flexion of a hip (thigh forward): negative X; of a knee (shin back): positive X;
- an arm raised sideways: +Z for the left shoulder, -Z for the right;
- an arm swung forward: negative X; elbow flexion (forearm forward): positive
  angles about the elbow's flexion axis, upper-arm direction x Z (the rest
  arms hang down and outwards, so this axis is not a world axis);
- spine twist: Y; side bend: Z.

Splits (deterministic for a seed):

=====================  ==========================================================
in-distribution        walking (hip -35..+25 deg, knee 0..60), arm swings
                       (shoulder +-40, elbow 0..60), shallow squats (knee <= 70)
out-of-distribution    kicks (hip flexion to -100), deep squats (knee to 120),
                       arms overhead (raised to 160), spine twist +-45 combined
                       with leg lifts: larger angles and combinations never seen
                       in the in-distribution motions
=====================  ==========================================================
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .body import load

__all__ = ["JOINT_LIMITS", "NAMED_POSES", "named_pose", "clamp_to_limits", "MOTIONS", "motion",
           "in_distribution", "out_of_distribution", "split", "align_rotvec",
           "elbow_flexion_axis"]

D = math.pi / 180

# per joint (min, max) of each axis-angle component, radians: a box that all
# generated poses respect (the OOD split pushes towards its edges)
JOINT_LIMITS = {
    "pelvis": ((-60, 60), (-180, 180), (-30, 30)),
    "left_hip": ((-120, 45), (-45, 45), (-30, 60)),
    "right_hip": ((-120, 45), (-45, 45), (-60, 30)),
    "spine1": ((-30, 45), (-30, 30), (-25, 25)),
    "spine2": ((-30, 45), (-30, 30), (-25, 25)),
    "spine3": ((-30, 45), (-30, 30), (-25, 25)),
    "left_knee": ((0, 150), (-10, 10), (-10, 10)),
    "right_knee": ((0, 150), (-10, 10), (-10, 10)),
    "left_ankle": ((-40, 40), (-20, 20), (-25, 25)),
    "right_ankle": ((-40, 40), (-20, 20), (-25, 25)),
    "left_foot": ((-30, 30), (-5, 5), (-5, 5)),
    "right_foot": ((-30, 30), (-5, 5), (-5, 5)),
    "neck": ((-40, 40), (-60, 60), (-30, 30)),
    "head": ((-40, 40), (-50, 50), (-30, 30)),
    "left_collar": ((-20, 20), (-20, 20), (-15, 30)),
    "right_collar": ((-20, 20), (-20, 20), (-30, 15)),
    "left_shoulder": ((-150, 90), (-90, 90), (-60, 170)),
    "right_shoulder": ((-150, 90), (-90, 90), (-170, 60)),
    "left_elbow": ((-150, 150), (-150, 150), (-20, 20)),
    "right_elbow": ((-150, 150), (-150, 150), (-20, 20)),
    "left_wrist": ((-60, 60), (-90, 90), (-40, 40)),
    "right_wrist": ((-60, 60), (-90, 90), (-40, 40)),
    "left_hand": ((-30, 30), (-10, 10), (-10, 10)),
    "right_hand": ((-30, 30), (-10, 10), (-10, 10)),
}


def _joint_index():
    return {n: i for i, n in enumerate(load().joint_names)}


def _limits_tensor(dtype=torch.float32) -> torch.Tensor:
    """(J, 3, 2) limits in radians, in the body's joint order."""
    names = load().joint_names
    return torch.tensor([JOINT_LIMITS[n] for n in names], dtype=dtype) * D


def clamp_to_limits(pose: torch.Tensor) -> torch.Tensor:
    """Clamp each axis-angle component to JOINT_LIMITS.  (B, J, 3) -> (B, J, 3)."""
    lim = _limits_tensor(pose.dtype)
    return torch.maximum(torch.minimum(pose, lim[..., 1]), lim[..., 0])


def align_rotvec(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Axis-angle of the shortest rotation taking direction a to direction b.  (3,), (3,) -> (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        return np.zeros(3)
    return axis / s * math.atan2(s, c)


def _arms_out(elevation_deg: float) -> dict:
    """Shoulder and elbow rotations that stretch both arms sideways, tilted down by elevation."""
    a = load()
    j = _joint_index()
    out = {}
    for side, sx in (("left", 1.0), ("right", -1.0)):
        sh, el, wr = (a.joints[j[f"{side}_{n}"]].astype(np.float64) for n in ("shoulder", "elbow", "wrist"))
        target = np.array([sx * math.cos(elevation_deg * D), -math.sin(elevation_deg * D), 0.0])
        out[f"{side}_shoulder"] = align_rotvec(el - sh, target)
        out[f"{side}_elbow"] = align_rotvec(wr - el, el - sh)   # straighten in the upper arm's frame
    return out


def _named(name: str) -> dict:
    if name == "rest":
        return {}
    if name == "t_pose":
        return _arms_out(0.0)
    if name == "a_pose":
        return _arms_out(45.0)
    if name == "star":   # the course's canonical pose: hips at 15 deg (legs 30 deg apart), arms out; SNARF uses pi/6
        return {**_arms_out(20.0), "left_hip": (0, 0, 15 * D), "right_hip": (0, 0, -15 * D)}
    if name == "sitting":
        return {"left_hip": (-90 * D, 0, 0), "right_hip": (-90 * D, 0, 0),
                "left_knee": (90 * D, 0, 0), "right_knee": (90 * D, 0, 0)}
    if name == "wrist_twist":   # the candy-wrapper artefact of LBS
        return {**_arms_out(0.0), "left_wrist": (170 * D, 0, 0)}
    if name == "arms_up":
        return {"left_shoulder": (0, 0, 150 * D), "right_shoulder": (0, 0, -150 * D)}
    raise KeyError(name)


NAMED_POSES = ("rest", "t_pose", "a_pose", "star", "sitting", "wrist_twist", "arms_up")


def named_pose(name: str, batch: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A named pose as a (batch, J, 3) axis-angle tensor.

    Names: rest (all zeros: the template's own slight A-pose), t_pose, a_pose,
    star (canonical space of lectures 05-06), sitting, wrist_twist, arms_up.
    """
    if name not in NAMED_POSES:
        raise ValueError(f"unknown pose {name!r}; named poses are: {', '.join(NAMED_POSES)}")
    j = _joint_index()
    pose = torch.zeros(batch, len(j), 3, dtype=dtype)
    for joint, rv in _named(name).items():
        pose[:, j[joint]] = torch.as_tensor(np.asarray(rv, dtype=np.float64), dtype=dtype)
    return pose


# ---------------------------------------------------------------- motions

def _set(pose, j, joint, axis, value):
    pose[:, j[joint], axis] = pose[:, j[joint], axis] + value


def elbow_flexion_axis(side: str) -> np.ndarray:
    """Unit axis of elbow flexion at rest: normalize((elbow - shoulder) x Z).  -> (3,)."""
    a, j = load(), _joint_index()
    upper = a.joints[j[f"{side}_elbow"]] - a.joints[j[f"{side}_shoulder"]]
    axis = np.cross(upper.astype(np.float64), [0.0, 0.0, 1.0])
    return axis / np.linalg.norm(axis)


def _flex_elbow(pose, j, side, angle):
    axis = torch.as_tensor(elbow_flexion_axis(side), dtype=pose.dtype)
    pose[:, j[f"{side}_elbow"]] += angle[:, None] * axis


def _walk(t, amp, j, pose):
    s = torch.sin(2 * math.pi * t)
    _set(pose, j, "left_hip", 0, -30 * D * amp * s - 5 * D)
    _set(pose, j, "right_hip", 0, 30 * D * amp * s - 5 * D)
    _set(pose, j, "left_knee", 0, 30 * D * amp * (1 + torch.sin(2 * math.pi * t - 1.2)))
    _set(pose, j, "right_knee", 0, 30 * D * amp * (1 - torch.sin(2 * math.pi * t - 1.2)))
    _set(pose, j, "left_shoulder", 0, 30 * D * amp * s)
    _set(pose, j, "right_shoulder", 0, -30 * D * amp * s)
    _flex_elbow(pose, j, "left", 20 * D * amp * (1 + s))
    _flex_elbow(pose, j, "right", 20 * D * amp * (1 - s))


def _arm_swing(t, amp, j, pose):
    s, c = torch.sin(2 * math.pi * t), torch.cos(2 * math.pi * t)
    _set(pose, j, "left_shoulder", 0, -40 * D * amp * s)
    _set(pose, j, "right_shoulder", 0, -40 * D * amp * c)
    _set(pose, j, "left_shoulder", 2, 30 * D * amp * (1 + c))
    _set(pose, j, "right_shoulder", 2, -30 * D * amp * (1 + s))
    _flex_elbow(pose, j, "left", 30 * D * amp * (1 + s))
    _flex_elbow(pose, j, "right", 30 * D * amp * (1 + c))


def _squat(t, amp, j, pose):
    d = 0.5 * (1 - torch.cos(2 * math.pi * t))      # 0 -> 1 -> 0
    for side in ("left", "right"):
        _set(pose, j, f"{side}_hip", 0, -70 * D * amp * d)
        _set(pose, j, f"{side}_knee", 0, 70 * D * amp * d)
        _set(pose, j, f"{side}_ankle", 0, -20 * D * amp * d)
    _set(pose, j, "spine1", 0, 15 * D * amp * d)
    _set(pose, j, "left_shoulder", 0, -60 * D * amp * d)
    _set(pose, j, "right_shoulder", 0, -60 * D * amp * d)


def _kick(t, amp, j, pose):
    d = torch.sin(math.pi * t).clamp(min=0)
    _set(pose, j, "right_hip", 0, -100 * D * amp * d)
    _set(pose, j, "right_knee", 0, 40 * D * amp * (1 - d))
    _set(pose, j, "left_shoulder", 2, 40 * D * amp * d)
    _set(pose, j, "right_shoulder", 2, -40 * D * amp * d)
    _set(pose, j, "spine1", 0, -10 * D * amp * d)


def _arms_overhead(t, amp, j, pose):
    d = 0.5 * (1 - torch.cos(2 * math.pi * t))
    _set(pose, j, "left_shoulder", 2, 160 * D * amp * d)
    _set(pose, j, "right_shoulder", 2, -160 * D * amp * d)
    _set(pose, j, "spine2", 2, 15 * D * amp * torch.sin(2 * math.pi * t))


def _twist_lift(t, amp, j, pose):
    s = torch.sin(2 * math.pi * t)
    for k in ("spine1", "spine2", "spine3"):
        _set(pose, j, k, 1, 15 * D * amp * s)
    _set(pose, j, "left_hip", 0, -80 * D * amp * s.clamp(min=0))
    _set(pose, j, "left_knee", 0, 90 * D * amp * s.clamp(min=0))
    _set(pose, j, "right_shoulder", 0, -90 * D * amp * (-s).clamp(min=0))
    _set(pose, j, "left_shoulder", 2, 90 * D * amp * s.abs())


MOTIONS = {"walk": _walk, "arm_swing": _arm_swing, "squat": _squat, "kick": _kick,
           "arms_overhead": _arms_overhead, "twist_lift": _twist_lift}


def motion(name: str, frames: int = 32, amplitude: float = 1.0, phase: float = 0.0,
           dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """One cycle of a motion, clamped to JOINT_LIMITS.  -> (frames, J, 3).

    Names: walk, arm_swing, squat (in-distribution at amplitude <= 1), kick,
    arms_overhead, twist_lift (out-of-distribution).
    """
    if name not in MOTIONS:
        raise ValueError(f"unknown motion {name!r}; motions are: {', '.join(MOTIONS)}")
    if frames < 1:
        raise ValueError(f"frames: expected a positive number, got {frames}")
    j = _joint_index()
    t = (torch.arange(frames, dtype=dtype) / frames + phase)
    pose = torch.zeros(frames, len(j), 3, dtype=dtype)
    MOTIONS[name](t, amplitude, j, pose)
    return clamp_to_limits(pose)


IN_DISTRIBUTION = (("walk", (0.6, 1.0)), ("arm_swing", (0.6, 1.0)), ("squat", (0.3, 1.0)))
OUT_OF_DISTRIBUTION = (("kick", (0.8, 1.0)), ("arms_overhead", (0.8, 1.0)),
                       ("twist_lift", (0.8, 1.0)), ("squat", (1.5, 1.7)))


def _sample(table, n: int, seed: int, dtype) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    k = len(table)
    which = torch.arange(n) % k
    out = []
    for i in range(n):
        name, (lo, hi) = table[int(which[i])]
        amp = lo + (hi - lo) * float(torch.rand((), generator=g))
        phase = float(torch.rand((), generator=g))
        out.append(motion(name, 1, amp, phase, dtype))
    return torch.cat(out)


def in_distribution(n: int = 64, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(n, J, 3) poses from the training-like motions (see the module docstring)."""
    return _sample(IN_DISTRIBUTION, n, seed, dtype)


def out_of_distribution(n: int = 64, seed: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(n, J, 3) poses with larger angles and unseen combinations."""
    return _sample(OUT_OF_DISTRIBUTION, n, seed, dtype)


def split(name: str, n: int = 64, seed: int | None = None, dtype: torch.dtype = torch.float32):
    """The lectures' splits by name: "train", "test_in" (in-distribution, other seed), "test_ood"."""
    if name == "train":
        return in_distribution(n, 0 if seed is None else seed, dtype)
    if name == "test_in":
        return in_distribution(n, 100 if seed is None else seed, dtype)
    if name == "test_ood":
        return out_of_distribution(n, 1 if seed is None else seed, dtype)
    raise ValueError(f"unknown split {name!r}; splits are: train, test_in, test_ood")
