# Demo size: a narrow MinkUNeXt-VINE trained for a few epochs on the simulated vineyard
# that `make demo` (`vinelpr demo`) leaves in runs/demo/data, already fused. For another
# dataset: --set data.root=DIR (run `vinelpr fuse DIR` first for the fused sensor).
# Minutes on a laptop CPU; everything not set here is the paper's default.
run:
  name: minkunext_vine_demo
  threads: 2
data:
  root: runs/demo/data
selection:
  sensor: fused
model:
  name: minkunext_vine
  options:
    stem_channels: 16
    encoder_channels: [16, 32, 32, 64]
    decoder_channels: 64
    descriptor_dim: 64
loss:
  matryoshka: {enabled: true, dims: [16, 32, 64], weights: [1.0, 0.5, 0.25]}
train:
  epochs: 10
  batch_size: 32
  batch_size_limit: 64
  chunk_size: 16
  milestones: [7]
  early_stop_patience: 4
validation:
  zones: 1
  zone_radius: 10.0
