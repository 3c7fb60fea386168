# Sanity check that PPO learns, with its own Stop: one source, small scenes (single rooms and
# hotel floors), binaural audio only (the probe of issue #8's setting), a 60-minute budget on a
# 2-core VM. `savn train --config configs/sanity.yaml`, then `savn eval --checkpoint runs/sanity`.
run_dir: runs/sanity
env:
  scenes: {name: procedural, seed: 0, train: 9, val: 4, test: 5, kinds: [room, hotel]}
  episode: {num_sources: 1, min_spacing: 1.5, source_height: 1.5}
  sensors: [audio]
  max_steps: 500
  seed: 0
sounds: {bank: synth, split: heard}
model: {agent: avnav-label, visual: [], goal_coef: 0.25}
# SoundSpaces' entropy bonus (0.2) kept the three moves near uniform for 388 k frames, and with
# 0.02 nothing was learned in 314 k frames either (RESULTS.md): the per-step audio cue is weak
# (a forward step changes the level by +-0.5 dB against 1.8 dB of clip-to-clip variation). The
# privileged goal head (model.goal_coef, training only, docs/training.md) teaches the recurrent
# state where the target is; the supervised Stop head removes the collapse the large entropy
# bonus guarded against, so the sanity run uses habitat's PointNav value.
ppo: {entropy_coef: 0.02}
train:
  frames: 720000
  num_envs: 8          # 1200 frames per update (SoundSpaces' Replica runs: 5 envs, 750)
  eval_every: 50
  eval_episodes: 100
  checkpoint_every: 5
  max_minutes: 55
eval: {episodes: 500, split: val}
