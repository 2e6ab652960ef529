# The final comparison: every method trained and tested on all stages, on Velodyne and
# Livox; MinkUNeXt-VINE also on the fused cloud, and MinkUNeXt-VINE++ (fusion plus the
# (q, d) re-ranking head); Scan Context as the handcrafted row. Beyond the paper, the
# (q, d, sc) head, which also sees the pair's Scan Context distance, gets a row per sensor.
name: final
title: Final comparison (all stages)
kind: final
methods: [pointnetvlad, minkloc3dv2, minkunext, minkunext_vine]
sensors: [velodyne, livox, fused]
rerank_inputs:
  - [q, d]
  - [q, d, sc]
handcrafted: [scancontext]
