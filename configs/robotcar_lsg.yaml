# SeqRelocNet, the paper's defaults (Sec. 4): Adam, lr 1e-4, weight decay 5e-4, batch 16 clips of 7 frames, 200 epochs, shorter side 256, all beta/gamma initialised to -3 and 0.
# Dataset: Oxford RobotCar (outdoor; translations z-scored; MapNet's colour jitter).
# Every key is documented in docs/training.md; unknown keys are errors.
model:
  name: lsg
  variant: full
  backbone: resnet34
  width: 1.0
  weights: imagenet  # torchvision's ResNet34 ImageNet weights (from the torch hub cache, else downloaded once)
  freeze_bn: false
data:
  steps: 7
  skip: 1
  random_skip: false
  shorter_side: 256
  normalization: mean_image  # the per-scene pixel-wise mean image (paper Sec. 4)
  crop: center
  color_jitter: [0.7, 0.7, 0.7, 0.5]
  validation: split  # the paper's protocol: train on every training sequence (no validation split here, so no best.pt; evaluation uses last.pt). holdout: validate on a held-out training sequence instead
  val_sequences: null  # with validation: holdout, the sequences held out (null: the last training sequence)
  frame_cache: auto  # read frames cached by 'geoloc prepare' when they are there and current
  num_workers: 4
loss:
  beta: -3.0
  gamma: 0.0
  learnable: true
optim:
  lr: 1.0e-4
  weight_decay: 5.0e-4
train:
  batch_size: 16
  epochs: 200
  max_steps: null
  seed: 0
  checkpoint_every: 500
  validate_every: null  # null: at the end of every epoch
  best_metric: mean_translation_m  # RobotCar reports means
  log_every: 20
  device: auto
  sync_bn: true
  precision: fp32  # the paper's; bf16 (or fp16) trains with mixed precision on a GPU
  compile: false  # torch.compile the network (see docs/training.md)
pgo:
  enabled: null  # null: on for lsg full, off otherwise
  alpha: 1.0
  model: paper
  prior_weights: null  # null: the learnt exp(-beta), exp(-gamma) of L_g
  edge_weights: null  # null: those of L_joint (L_vo without it)
  max_iterations: 50
  tol: null
eval:
  batch_size: 8
  attention_frames: 4
