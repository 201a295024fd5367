"""The benchmark's agents: the method registry, the learners (PPO family, VL-SAFE, DDPG) and the classical driver."""
