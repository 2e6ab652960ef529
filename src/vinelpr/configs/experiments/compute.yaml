# Compute cost: parameters, multiply-accumulates and CPU latency per scan of every
# backbone (at the scale's size) and of the re-ranking heads, plus Scan Context.
name: compute
title: Compute cost of backbones and re-ranking heads
kind: compute
methods: [pointnetvlad, minkloc3dv2, minkunext, minkunext_vine]
sensors: [fused]
rerank_inputs:
  - [q, d]
  - [q, d, q*d]
  - [q, d, q-d]
  - [q, d, q-d, q*d]
handcrafted: [scancontext]
