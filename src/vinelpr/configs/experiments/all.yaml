# Every experiment of the paper, sharing trained models between them.
name: all
title: All experiments
kind: suite
include: [fusion-ablation, cross-sensor, rerank-ablation, cross-season, final, blt-rerank, compute]
