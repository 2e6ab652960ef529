# Baseline: PointNetVLAD (256-d, 4096 points per cloud) with its lazy quadruplet loss
# (alpha 0.5, beta 0.2). Switch the sensor with --set selection.sensor=velodyne
run:
  name: pointnetvlad
data:
  root: data/tempo-vine
selection:
  sensor: livox
# The input the baselines were published with (the point-cloud benchmark's): 4,096
# points of the scan, centred and scaled into [-1, 1] by the cloud's own extent.
# Unlike the benchmark's submaps the ground is kept. MinkUNeXt-VINE keeps its 60 m crop
# and 0.6 m voxels (METHOD.md section 2).
preprocess:
  max_range: 100.0
  scaling: extent
  sample_points: 4096
model:
  name: pointnetvlad
loss:
  name: lazy_quadruplet
  lazy_quadruplet: {alpha: 0.5, beta: 0.2}
  matryoshka: {enabled: false}
train:
  epochs: 200
  batch_size: 2048
  chunk_size: 128
  milestones: [75, 150]
