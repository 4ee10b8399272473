"""Kept for imports written before `flypose_data.core`: the definitions live in core/keypoints.py."""

from .core.keypoints import *  # noqa: F401,F403
from .core.keypoints import __all__  # noqa: F401
