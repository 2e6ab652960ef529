# Baseline: the full MinkUNeXt (512-d) with Truncated Smooth-AP on the whole descriptor
# (no Matryoshka), as in its reference code. Switch the sensor with
#   --set selection.sensor=velodyne
run:
  name: minkunext
data:
  root: data/tempo-vine
selection:
  sensor: livox
model:
  name: minkunext
loss:
  name: truncated_smooth_ap
  smooth_ap: {tau: 0.01, positives_per_query: 4}
  matryoshka: {enabled: false}
train:
  epochs: 200
  batch_size: 2048
  chunk_size: 128
  milestones: [75, 150]
