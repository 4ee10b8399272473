# FlyPose-104 release metadata. `flypose-data release build` reads this file, the annotations
# and the images, and writes dist/FlyPose-104-v<version>/ plus a reproducible zip.
name: FlyPose-104
version: 1.0.0
status: draft   # set to 'final' when licence and creators below are confirmed by the maintainers
description: >-
  104 aerial images with 193 persons annotated by hand with boxes and the 17 COCO keypoints with
  visibility flags, taken from 5 to 50 m altitude, top-down and oblique, over snow, dirt, concrete,
  water and grass. The test set of the FlyPose paper (WACV 2026).
homepage: https://arxiv.org/abs/2601.05747
licence:
  id: CC-BY-4.0      # placeholder until the maintainers confirm the licence
  name: Creative Commons Attribution 4.0 International
  url: https://creativecommons.org/licenses/by/4.0/
citation: |   # placeholder: replace with the paper's BibTeX entry (arXiv 2601.05747)
  @inproceedings{flypose2026,
    title     = {FlyPose},
    booktitle = {IEEE/CVF Winter Conference on Applications of Computer Vision (WACV)},
    year      = {2026}
  }
creators:
  - name: FlyPose authors   # placeholder: list each creator with affiliation
expected:
  images: 104
  persons: 193
  altitude_m: [5, 50]
# Per-image attributes (collection, background, viewpoint, altitude_m), one row per image file.
images_file: images.csv
