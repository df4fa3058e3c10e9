# Smoke test: a few steps in seconds on 2 CPU cores at 160x120 (geoloc synth's default size).
# Not for accuracy: the network is 1/16 of the paper's width on ResNet18 and starts from random.
model:
  name: lsg
  variant: full
  backbone: resnet18
  width: 0.0625
  weights: random
  options:
    fc_hidden: 64
data:
  steps: 3
  skip: 1
  shorter_side: 120  # 160x120 frames, centre-cropped to 160x96 (multiples of 32)
  normalization: mean_image
  validation: split  # geoloc synth writes a ValSplit.txt: validate on it (best.pt)
loss:
  beta: -3.0
  gamma: 0.0
optim:
  lr: 1.0e-3
  weight_decay: 5.0e-4
train:
  batch_size: 2
  epochs: 1
  max_steps: 6
  seed: 0
  checkpoint_every: 3
  validate_every: 6
  log_every: 1
pgo:
  alpha: 1.0
  max_iterations: 20
eval:
  batch_size: 4
  attention_frames: 2
