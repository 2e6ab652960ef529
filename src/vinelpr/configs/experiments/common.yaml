# Shared by every experiment in this folder: the methods (base training configuration
# of each, relative to this file) and the scales. A scale lists configuration overrides
# (`section.key=value`, as after `vinelpr train --set`) applied on top of a method's
# base configuration, for every method (`train`) and per method (`methods`).
#   full: the paper's settings (200 epochs, batches of 2048, the full networks): a GPU.
#   demo: narrow networks and a few epochs, so every experiment fits a laptop CPU; every
#         learned method gives a 64-d descriptor, so the comparison is at equal size;
#         a batch (at most 64 clouds) is one chunk, so it takes a single pass.
#   tiny: the smoke test (one epoch of very small networks), seconds per model.
methods:
  minkunext_vine: {label: MinkUNeXt-VINE, config: ../minkunext_vine_fused.yaml}
  minkunext: {label: MinkUNeXt, config: ../minkunext.yaml}
  minkloc3dv2: {label: MinkLoc3Dv2, config: ../minkloc3dv2.yaml}
  pointnetvlad: {label: PointNetVLAD, config: ../pointnetvlad.yaml}

# Overrides for the BLT-like data: the PointNetVLAD-style zone split (15 m discs).
datasets:
  tempo_vine: []
  blt: [selection.split=zones]

scales:
  full:
    simulate: {preset: tempo-vine}
    simulate_blt: {preset: blt}
    train: []
    methods: {}
    rerank: {steps: 10000, k: 25, batch_size: 1024}
    latency_scans: 32
  demo:
    simulate: {preset: demo}
    simulate_blt: {preset: blt}
    train:
      - train.epochs=3
      - train.batch_size=32
      - train.batch_size_limit=64
      - train.chunk_size=64
      - train.milestones=[2]
      - validation.zones=2
      - validation.zone_radius=10.0
    methods:
      minkunext_vine:
        - "model.options={stem_channels: 16, encoder_channels: [16, 32, 32, 64], decoder_channels: 64, descriptor_dim: 64}"
        - "loss.matryoshka={enabled: true, dims: [16, 32, 64], weights: [1.0, 0.5, 0.25]}"
      minkunext:
        - "model.options={stem_channels: 16, encoder_channels: [16, 32, 32, 64], decoder_channels: [64, 64, 64], descriptor_dim: 64}"
      minkloc3dv2:
        - "model.options={descriptor_dim: 64}"
      pointnetvlad:
        - "model.options={num_points: 1024, feature_size: 256, num_clusters: 16, descriptor_dim: 64}"
    rerank: {steps: 3000, k: 25, batch_size: 1024}
    latency_scans: 16
  tiny:
    simulate:
      preset: tiny
      campaigns: ["02", "05", "08"]
      set: [trajectory.scan_spacing_m=5.0]
    simulate_blt:
      preset: blt
      campaigns: ["01", "02", "03"]
      set: [block.n_rows=3, "block.row_length_m=[28.0, 32.0]", trajectory.run1_rows=2, trajectory.scan_spacing_m=4.0]
    train:
      - train.epochs=1
      - train.batch_size=16
      - train.chunk_size=16
      - train.milestones=[]
      - validation.enabled=false
      - train.tensorboard=false
    methods:
      minkunext_vine:
        - "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], decoder_channels: 32, descriptor_dim: 32}"
        - "loss.matryoshka={enabled: true, dims: [8, 16, 32], weights: [1.0, 0.5, 0.25]}"
      minkunext:
        - "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], decoder_channels: [32, 32, 32], descriptor_dim: 32}"
      minkloc3dv2:
        - "model.options={planes: [16, 32, 16, 8], descriptor_dim: 32}"
      pointnetvlad:
        - "model.options={num_points: 256, feature_size: 64, num_clusters: 4, descriptor_dim: 32}"
    rerank: {steps: 40, k: 10, batch_size: 256}
    latency_scans: 2
