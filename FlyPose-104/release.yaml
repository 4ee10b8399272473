# FlyPose-104 release metadata. `flypose-data release build` reads this file, the annotations
# and the images, and writes dist/FlyPose-104-v<version>/ plus a reproducible zip.
name: FlyPose-104
version: 1.0.0
status: draft   # 'final' only once the maintainers have stated the licence: release build refuses it before
description: >-
  104 aerial images with 193 persons annotated by hand with boxes and the 17 COCO keypoints with
  visibility flags, taken from 5 to 50 m altitude, top-down and oblique, over snow, dirt, concrete,
  water and grass. The test set of the FlyPose paper (WACV 2026).
homepage: https://github.com/farooqhassaan/FlyPose
# No licence text is published: the authors hand FlyPose-104 out for research purposes through a
# request form linked from the repository README. The release says so instead of claiming one.
licence:
  id: unknown
  name: Not published. Available for research purposes through the request form linked from the FlyPose repository README; terms are set by the maintainers
  url: https://github.com/farooqhassaan/FlyPose
# date_published: YYYY-MM-DD   # the release date, when the maintainers publish it (croissant.json datePublished)
citation: |   # as the FlyPose repository gives it
  @InProceedings{Farooq_2026_WACV,
      author    = {Farooq, Hassaan and Brenner, Marvin and St\"utz, Peter},
      title     = {FlyPose: Towards Robust Human Pose Estimation From Aerial Views},
      booktitle = {Proceedings of the IEEE/CVF Winter Conference on Applications of Computer Vision (WACV)},
      month     = {March},
      year      = {2026},
      pages     = {8617-8627}
  }
creators:
  - {name: Hassaan Farooq, affiliation: Universität der Bundeswehr München}
  - {name: Marvin Brenner, affiliation: Universität der Bundeswehr München}
  - {name: Peter Stütz, affiliation: Universität der Bundeswehr München}
expected:
  images: 104
  persons: 193
  altitude_m: [5, 50]
# Per-image attributes (collection, background, viewpoint, altitude_m), one row per image file.
images_file: images.csv
