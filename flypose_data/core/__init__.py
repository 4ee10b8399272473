"""The typed core every layer reads through.

- `geometry`: box conventions, exact clipping, the area rule, IoU, size ranges, keypoint counts.
- `keypoints`: the COCO-17 names, skeleton, flip pairs and OKS sigmas (the one source of truth).
- `records`: the shape of one COCO image or annotation record.
- `PersonSet`: images and persons as numpy columns beside the records; `from_coco`, `save`,
  grouping, subsets, `to_pandas()`.
- `BuiltSet`, `ImageFolder`, `locate_images`: where a set's images lie, checked against its roots.
"""

from .built_set import BuiltSet, ImageFolder, ImageLocator, locate_images
from .person_set import Image, PersonSet, coco_document

__all__ = ["BuiltSet", "Image", "ImageFolder", "ImageLocator", "PersonSet", "coco_document", "locate_images"]
