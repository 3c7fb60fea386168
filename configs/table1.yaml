# The config of Table I on savn (issue #30): the report's sounds (ESC-50, prepared once with
# `savn data esc50 --source ../shared/data/esc50-16k` into data/sounds/esc50), the small
# procedural scenes of the sanity run (single rooms and hotel floors, 9 / 4 / 5), binaural audio
# only, and one training recipe for every learned agent. The four settings are flags:
#   savn train --config configs/table1.yaml --setting 2-heard --agent avnav-label
# (--setting sets env.episode.num_sources and sounds.split). Bake the scenes first
# (`savn acoustics bake --config configs/table1.yaml --splits train val test`, ~8 min).
#
# The recipe, the same for every learned agent (RESULTS.md, "#30 — learning cheaply enough",
# for the ablations behind each line):
# - the supervised Stop head and the privileged goal head (training only; docs/training.md);
# - a supervised warm-up of 48 000 random-walk frames before PPO (counted in train.frames):
#   perception, GRU, goal and Stop heads trained on the privileged targets, no action imitated;
# - SoundSpaces' Replica PPO values except entropy 0.02 (as the sanity run) and a 3x learning
#   rate (7.5e-4, decayed linearly as SoundSpaces' 2.5e-4).
# Measured at 240 k frames it does not yet reach issue #30's target (RESULTS.md).
run_dir: runs/table1
env:
  scenes: {name: procedural, seed: 0, train: 9, val: 4, test: 5, kinds: [room, hotel]}
  episode: {num_sources: 2, min_spacing: 1.5, source_height: 1.5}
  sensors: [audio]
  max_steps: 500
  seed: 0
sounds: {bank: esc50, split: heard}
model: {agent: avnav-label, visual: [], goal_coef: 0.25}
ppo: {entropy_coef: 0.02, lr: 7.5e-4}
warmup: {frames: 48000, epochs: 6}
train:
  frames: 1000000
  num_envs: 8          # 1200 frames per update (SoundSpaces' Replica runs: 5 envs, 750)
  eval_every: 25
  eval_episodes: 100
  checkpoint_every: 5
eval: {episodes: 500, split: test}
