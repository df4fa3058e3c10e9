# A few-minute CPU run: a narrow network (1/4 of ResNet34's width), small images, short clips.
# Enough to see the losses fall on a synthetic scene (geoloc synth), not to reproduce the paper.
model:
  name: lsg
  variant: full
  backbone: resnet34
  width: 0.25
  weights: random  # no pretrained weights at this width
  options:
    fc_hidden: 256
data:
  steps: 5
  skip: 1
  shorter_side: 64   # 160x120 synthetic frames -> 85x64, centre-cropped to 64x64
  normalization: mean_image
  crop: center
  validation: split  # geoloc synth writes a ValSplit.txt: validate on it (best.pt)
loss:
  beta: -3.0
  gamma: 0.0
optim:
  lr: 1.0e-3
  weight_decay: 5.0e-4
train:
  batch_size: 8
  epochs: 2
  seed: 0
  checkpoint_every: 50
  log_every: 5
pgo:
  alpha: 1.0
  max_iterations: 50
eval:
  batch_size: 8
