# Cross-sensor: MinkUNeXt-VINE trained on one sensor configuration and tested on
# another (flowering stage); the fused -> fused row is the same-sensor reference.
name: cross-sensor
title: Cross-sensor generalisation, flowering stage
kind: cross_sensor
methods: [minkunext_vine]
stages: [flowering]
cross_sensor:
  - [livox, velodyne]
  - [velodyne, livox]
  - [fused, livox]
  - [fused, velodyne]
  - [fused, fused]
