"""COCO-17 keypoints: the one source of truth for names, skeleton, flip pairs and OKS sigmas."""

from __future__ import annotations

__all__ = ["KEYPOINT_NAMES", "NUM_KEYPOINTS", "SKELETON", "FLIP_PAIRS", "OKS_SIGMAS", "FACE_KEYPOINTS",
           "BODY_KEYPOINTS", "PERSON_CATEGORY", "flip_permutation",
           "person_category"]

KEYPOINT_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
NUM_KEYPOINTS = len(KEYPOINT_NAMES)

# 1-based pairs, exactly as in person_keypoints_val2017.json.
SKELETON: tuple[tuple[int, int], ...] = (
    (16, 14), (14, 12), (17, 15), (15, 13), (12, 13), (6, 12), (7, 13), (6, 7),
    (6, 8), (7, 9), (8, 10), (9, 11), (2, 3), (1, 2), (1, 3), (2, 4), (3, 5), (4, 6), (5, 7),
)

# 0-based index pairs swapped by a horizontal flip.
FLIP_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, KEYPOINT_NAMES.index("right_" + name[5:]))
    for i, name in enumerate(KEYPOINT_NAMES) if name.startswith("left_")
)

# pycocotools COCOeval Params.kpt_oks_sigmas, in KEYPOINT_NAMES order.
OKS_SIGMAS: tuple[float, ...] = (
    0.26, 0.25, 0.25, 0.35, 0.35, 0.79, 0.79, 0.72, 0.72,
    0.62, 0.62, 1.07, 1.07, 0.87, 0.87, 0.89, 0.89,
)
OKS_SIGMAS = tuple(s / 10.0 for s in OKS_SIGMAS)

FACE_KEYPOINTS: tuple[int, ...] = (0, 1, 2, 3, 4)
BODY_KEYPOINTS: tuple[int, ...] = tuple(range(5, 17))

PERSON_CATEGORY: dict = {
    "id": 1,
    "name": "person",
    "supercategory": "person",
    "keypoints": list(KEYPOINT_NAMES),
    "skeleton": [list(p) for p in SKELETON],
}


def person_category() -> dict:
    """A fresh copy of PERSON_CATEGORY for a document that will be written or changed: a shared
    dict put in one document would carry any edit of it into every later one."""
    return {**PERSON_CATEGORY, "keypoints": list(KEYPOINT_NAMES), "skeleton": [list(p) for p in SKELETON]}


def flip_permutation() -> list[int]:
    """Index map: flipped[i] takes the keypoint at perm[i]."""
    perm = list(range(NUM_KEYPOINTS))
    for a, b in FLIP_PAIRS:
        perm[a], perm[b] = b, a
    return perm
