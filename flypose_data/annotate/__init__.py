"""The annotation round trip: pre-labels out, a person's corrections back, nothing lost.

- `labelstudio`: Label Studio's labeling config, tasks and exports (one writer, one reader).
- `queue`: the review order (validator findings, eval errors, model uncertainty).
- `corrections`: an export applied onto its base set, and the change log.
- `roundtrip`: what the CLI runs (tasks out, corrections in).
- `client`: a live server through label-studio-sdk (push, pull).
- `backend`: Label Studio's ML backend protocol over `predict` (`annotate serve`).
- `agreement`: per-keypoint agreement of two annotators and the OKS sigmas it implies.
- `cvat`: CVAT for images 1.1 XML, both ways.
"""
