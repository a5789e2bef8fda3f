"""Where garments sit on the body: one table of joint sets and height bands (lectures 01, 08).

``REGIONS`` names sets of body joints; a garment covers the vertices of those joints'
parts within a rest-pose height band:

- open sheets (lecture 01, ``GARMENTS``): faces whose mean summed skinning weight over the
  region's joints exceeds 1/2 and whose centroid height lies in the band
  (``garment_region``), then saw teeth pruned and the largest piece kept;
- outfits (lecture 08): the shirt covers the vertices labelled with the "torso" joints
  between the hem and the neck, and the upper arms up to the sleeve length; the skirt
  hangs around the vertices of the "legs" joints.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

from ..body import load
from .topology import largest_component, prune_teeth

__all__ = ["REGIONS", "GARMENTS", "garment_region"]

REGIONS = {
    "shirt": ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar", "left_shoulder",
              "right_shoulder"),
    "shorts": ("pelvis", "left_hip", "right_hip", "spine1"),
    "torso": ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar"),
    "legs": ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "spine1"),
}

# open sheet kind -> (joints whose summed skinning weight selects a face, rest-pose height band (m))
GARMENTS = {
    "shirt": (REGIONS["shirt"], (0.12, np.inf)),
    "shorts": (REGIONS["shorts"], (-0.25, 0.16)),
}


@functools.lru_cache(maxsize=8)
def _region(kind: str):
    if kind not in GARMENTS:
        raise ValueError(f"kind: expected one of {sorted(GARMENTS)}, got {kind!r}")
    a = load()
    joints, (y_lo, y_hi) = GARMENTS[kind]
    w = a.weights / a.weights.sum(1, keepdims=True)
    weight = w[:, [a.joint_names.index(j) for j in joints]].sum(1)        # (V,)
    faces = a.faces
    face_weight = weight[faces].mean(1)
    height = a.vertices[faces][:, :, 1].mean(1)
    keep = (face_weight > 0.5) & (height > y_lo) & (height < y_hi)
    keep = prune_teeth(faces, keep)
    keep = largest_component(faces, keep)
    ids, local = np.unique(faces[keep], return_inverse=True)
    return ids, local.reshape(-1, 3)


def garment_region(kind: str = "shirt") -> tuple[torch.Tensor, torch.Tensor]:
    """The body vertices and faces a garment is made of.

    Faces are kept where the mean over their corners of sum_{k in joints(kind)} w_ik
    exceeds 1/2 and the rest-pose height of their centroid lies in the kind's band;
    saw teeth along the cut are pruned and the largest connected piece is kept.

    Returns vertex_ids (P,) int64 indices into the body's V vertices and
    faces (Q, 3) int64 indices into those P vertices.
    """
    ids, faces = _region(kind)
    return torch.as_tensor(ids), torch.as_tensor(faces)
