name: okutama_action
title: Okutama-Action
format: okutama_txt
modality: rgb
splits: [train, test]
layout:
  description: |
    SOURCE is the frames folder of one split, e.g. TrainSetFrames/:
      Labels/MultiActionLabels/3840x2160/<video>.txt
      frames/<video>/<frame>.jpg       (1280x720 extracted frames)
    Boxes are in 4K coordinates and are scaled to the 1280x720 frames (reader_options).
  annotations: ["Labels/MultiActionLabels/3840x2160/*.txt", "Labels/*.txt", "*.txt"]
  images: ["frames", "Extracted-Frames-1280x720", "."]
reader_options:
  frame_pattern: "{video}/{frame}.jpg"
  label_size: [3840, 2160]
  frame_size: [1280, 720]
classes:
  person: [Person]
licence: "Okutama-Action terms (research use)"
citation: "Barekatain et al., Okutama-Action: An Aerial View Video Dataset for Concurrent Human Action Detection, CVPRW 2017"
homepage: http://okutama-action.org/
notes: |
  Rows with lost=1 are dropped as lost_track (the box is meaningless). 'generated' (interpolated)
  rows are kept; the flag is not written to the output.
