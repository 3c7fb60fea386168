env:
  scenes:
    name: procedural
    seed: 0
    train: 9
    val: 4
    test: 5
    kinds:
    - room
    - hotel
  episode:
    num_sources: 2
    min_spacing: 1.5
    source_height: 1.5
  sensors:
  - audio
  - pose
  max_steps: 500
  seed: 0
  num_threads: 1
sounds:
  bank: esc50
  path: null
  split: heard
  seed: 0
episodes:
  num: 2000
  seed: 0
  out: null
model:
  agent: avnav-label
  visual: []
  hidden_size: 512
  class_block: 64
  alpha: 0.01
  stop_head: supervised
  goal_coef: 0.25
  extractor_checkpoint: null
ppo:
  rollout_steps: 150
  epochs: 4
  num_minibatches: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.1
  clip_decay: true
  clip_value: true
  value_coef: 0.5
  entropy_coef: 0.02
  lr: 0.00075
  adam_eps: 1.0e-05
  lr_decay: true
  max_grad_norm: 0.5
  norm_adv: true
  stop_coef: 1.0
train:
  frames: 240000
  num_envs: 8
  seed: 0
  device: auto
  eval_every: 25
  eval_episodes: 100
  eval_split: val
  checkpoint_every: 5
  max_minutes: 0.0
  torch_threads: 1
  env_threads: 1
  compile: false
eval:
  episodes: 500
  split: val
  num_envs: 16
  seed: 0
  greedy: false
extractor:
  train_examples: 24000
  val_examples: 2400
  num_sources:
  - 2
  - 3
  decorrelate_steps: 3
  epochs: 10
  batch_size: 64
  lr: 0.001
  base_channels: 32
  mask_max: 4.0
  seed: 0
warmup:
  frames: 48000
  epochs: 6
  lr: 0.001
  stop_prob: 0.02
  goal_coef: 1.0
run_dir: runs/sanity
