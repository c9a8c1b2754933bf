"""PPO from scratch (Schulman et al. 2017) with stable-baselines3: the paper's RL baseline."""
