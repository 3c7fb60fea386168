# Quickstart, the main job of `make run`: train avnav-label for a few minutes on the embedded
# synthetic sound bank (no download), 2 sources in small procedural scenes (single rooms and
# hotel floors), depth + binaural audio; then `savn eval` it and the random-with-perfect-stop
# baseline on the same 100 val episodes. A few minutes is far from a trained agent (see
# RESULTS.md for longer runs); it shows the whole pipeline working end to end.
run_dir: runs/quickstart
env:
  scenes: {name: procedural, seed: 0, train: 9, val: 4, test: 5, kinds: [room, hotel]}
  split: train
  episode: {num_sources: 2, min_spacing: 1.5, source_height: 1.5}
  sensors: [depth, audio]
  max_steps: 500
  seed: 0
sounds:
  bank: synth     # synth (embedded) | esc50 (after `savn data esc50`) | path of a prepared bank
  split: heard    # heard | unheard
model: {agent: avnav-label, visual: [depth]}
train:
  frames: 19200
  num_envs: 16
  eval_every: 0
  checkpoint_every: 4
eval: {episodes: 100, split: val}
episodes:
  num: 2000
  seed: 0
