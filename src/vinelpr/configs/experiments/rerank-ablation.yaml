# Re-ranking ablation: per phenological stage and per sensor configuration, the
# MinkUNeXt-VINE retrieval without re-ranking and with each head input combination: the
# paper's four, and (beyond the paper) q, d with the pair's Scan Context distance.
name: rerank-ablation
title: Re-ranking ablation per stage and input combination
kind: rerank_ablation
methods: [minkunext_vine]
sensors: [livox, velodyne, fused]
stages: [early_growth, flowering, pre_harvest]
rerank_inputs:
  - [q, d]
  - [q, d, q*d]
  - [q, d, q-d]
  - [q, d, q-d, q*d]
  - [q, d, sc]
