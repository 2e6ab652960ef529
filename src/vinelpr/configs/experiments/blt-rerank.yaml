# BLT: a BLT-like vineyard seen by one Ouster OS1-16, PointNetVLAD-style test zones
# (15 m discs), MinkUNeXt-VINE without and with the paper's (q, d) re-ranking head and
# the default (q, d, sc) head (beyond the paper).
name: blt-rerank
title: BLT-like dataset (Ouster OS1-16), re-ranking
kind: blt_rerank
dataset: blt
protocol: zones
methods: [minkunext_vine]
sensors: [ouster]
rerank_inputs:
  - [q, d]
  - [q, d, sc]
