# What `vinelpr demo` runs: MinkUNeXt-VINE on Livox, Velodyne and the fused cloud, all
# stages, each without and with its (q, d) re-ranking head.
name: demo
title: MinkUNeXt-VINE++ on the simulated vineyard
kind: final
methods: [minkunext_vine]
sensors: [livox, velodyne, fused]
rerank_inputs:
  - [q, d]
