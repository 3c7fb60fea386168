"""Reinforcement learning: one recurrent PPO (`ppo.py`), its rollout storage (`storage.py`),
checkpoints (`checkpoint.py`). The training loop that drives them is `savn.train`."""
