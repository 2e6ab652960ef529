# What `vinelpr demo` runs: MinkUNeXt-VINE on Livox, Velodyne and the fused cloud, all
# stages, each without re-ranking, with the paper's (q, d) head and with the default
# (q, d, sc) head, which also sees the pair's Scan Context distance (beyond the paper).
name: demo
title: MinkUNeXt-VINE++ on the simulated vineyard
kind: final
methods: [minkunext_vine]
sensors: [livox, velodyne, fused]
rerank_inputs:
  - [q, d]
  - [q, d, sc]
