# Cross-season: MinkUNeXt-VINE on the fused cloud trained on stage A and tested on
# stage B. model_transfer: evaluated within B (run2 against run1 + run3 of B);
# map_transfer: the "old map" case, database from A and queries from B.
name: cross-season
title: Cross-season generalisation (fused MinkUNeXt-VINE)
kind: cross_season
methods: [minkunext_vine]
sensors: [fused]
stages: [early_growth, flowering, pre_harvest]
variants: [model_transfer, map_transfer]
