# Baseline: MinkLoc3Dv2 (256-d) with Truncated Smooth-AP on the whole descriptor, as in
# its paper. Switch the sensor with --set selection.sensor=velodyne
run:
  name: minkloc3dv2
data:
  root: data/tempo-vine
selection:
  sensor: livox
model:
  name: minkloc3dv2
loss:
  name: truncated_smooth_ap
  smooth_ap: {tau: 0.01, positives_per_query: 4}
  matryoshka: {enabled: false}
train:
  epochs: 200
  batch_size: 2048
  chunk_size: 128
  milestones: [75, 150]
