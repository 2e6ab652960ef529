# MinkUNeXt-VINE (192-d) trained on the fused Livox + Velodyne pseudo-sensor (make it with
# `vinelpr fuse data/tempo-vine`) with Truncated Smooth-AP
# and Matryoshka prefixes (METHOD.md section 4). Every value not set here is the paper's
# default (see vinelpr.training.config). A smaller try on a laptop CPU:
#   vinelpr train --config configs/minkunext_vine_fused.yaml \
#     --set train.epochs=5 --set train.batch_size=32 --set train.chunk_size=16
run:
  name: minkunext_vine_fused
data:
  root: data/tempo-vine
  resample_distance: 1.0
  positive_radius: 5.0
  negative_radius: 13.0
selection:
  sensor: fused
  split: tempo_vine
  runs: [run1, run3]
model:
  name: minkunext_vine
loss:
  name: truncated_smooth_ap
  smooth_ap: {tau: 0.01, positives_per_query: 4}
  matryoshka: {enabled: true, dims: [64, 128, 192], weights: [1.0, 0.5, 0.25]}
train:
  epochs: 200
  batch_size: 2048
  multistage: true
  chunk_size: 128
  lr: 0.001
  weight_decay: 0.0001
  milestones: [75, 150]
  gamma: 0.1
