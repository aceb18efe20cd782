"""Learning controllers: the MDP (Eq. 4-9, 16-17), the vectorised env, PPO (Eq. 11-15), the trainer,
checkpoints, the online learner and the Gymnasium env."""
