name: dronergbt
title: DroneRGBT (RGB-T crowd counting)
format: points_xml
modality: rgb
splits: [Train, Test]
layout:
  description: |
    SOURCE is one split folder, e.g. DroneRGBT/Test/:
      GT_/<n>R.xml    (one <point> per person)
      RGB/<n>.jpg     Infrared/<n>R.jpg
    Point labels, not boxes: conversion needs an explicit --point-box-size PX.
  annotations: ["GT_/*.xml"]
  images: ["RGB"]
reader_options:
  strip_label_suffix: "R"
classes:
  person: [person]
licence: "See the homepage (research use)"
citation: "Peng et al., RGB-T Crowd Counting from Drone: A Benchmark and MMCCN Network, ACCV 2020"
homepage: https://github.com/VisDrone/DroneRGBT
notes: |
  Boxes made from points are pseudo boxes (attributes.pseudo_box: true): keep them out of box
  regression evaluation. Without --point-box-size the converter refuses.
