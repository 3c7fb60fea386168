# Quickstart: procedural scenes (9/4/5), the embedded synthetic sound bank, 3 sources.
run_dir: runs/quickstart
env:
  scenes: {name: procedural, seed: 0, train: 9, val: 4, test: 5}
  split: train
  episode: {num_sources: 3, min_spacing: 1.5, source_height: 1.5}
  sensors: [rgb, depth, audio]
  max_steps: 500
  seed: 0
sounds:
  bank: synth     # synth (embedded) | esc50 (after `savn data esc50`) | path of a prepared bank
  split: heard    # heard | unheard
episodes:
  num: 2000
  seed: 0
