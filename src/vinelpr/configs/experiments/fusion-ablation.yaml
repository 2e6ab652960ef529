# Fusion ablation: every learned method on Livox, Velodyne and the early-fused cloud,
# trained and tested on the flowering stage (run2 queries against run1 + run3).
name: fusion-ablation
title: Fusion ablation, flowering stage
kind: fusion_ablation
methods: [pointnetvlad, minkloc3dv2, minkunext, minkunext_vine]
sensors: [livox, velodyne, fused]
stages: [flowering]
