# Baseline: PointNetVLAD (256-d, 4096 points per cloud) with its lazy quadruplet loss
# (alpha 0.5, beta 0.2). Switch the sensor with --set selection.sensor=velodyne
run:
  name: pointnetvlad
data:
  root: data/tempo-vine
selection:
  sensor: livox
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
