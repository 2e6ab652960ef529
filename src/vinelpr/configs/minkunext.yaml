# Baseline: the full MinkUNeXt (512-d) with Truncated Smooth-AP on the whole descriptor
# (no Matryoshka), as in its reference code. Switch the sensor with
#   --set selection.sensor=velodyne
run:
  name: minkunext
data:
  root: data/tempo-vine
selection:
  sensor: livox
# The input the baselines were published with (the point-cloud benchmark's): 4,096
# points of the scan, centred and scaled into [-1, 1] by the cloud's own extent, quantised
# with voxel size 0.01.
# Unlike the benchmark's submaps the ground is kept. MinkUNeXt-VINE keeps its 60 m crop
# and 0.6 m voxels (METHOD.md section 2).
preprocess:
  max_range: 100.0
  scaling: extent
  sample_points: 4096
  quantization: 0.01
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
