# The report's protocol (Table I): procedural scenes 9 / 4 / 5 (train / val / test), RGB +
# binaural audio, the embedded synthetic bank (or `--set sounds.bank=esc50` after
# `savn data esc50`). The four settings are flags, not files:
#   savn train --config configs/report.yaml --agent disentangler --setting 3-unheard
# (--setting sets env.episode.num_sources and sounds.split). SoundSpaces' Replica values for
# PPO are the defaults of the `ppo` section.
run_dir: runs/report
env:
  scenes: {name: procedural, seed: 0, train: 9, val: 4, test: 5}
  episode: {num_sources: 2, min_spacing: 1.5, source_height: 1.5}
  sensors: [rgb, audio]
  max_steps: 500
  seed: 0
sounds: {bank: synth, split: heard}
model: {agent: avnav-label, visual: [rgb]}
train:
  frames: 30000000
  num_envs: 16
  eval_every: 50
  eval_episodes: 200
  checkpoint_every: 10
eval: {episodes: 1000, split: test}
