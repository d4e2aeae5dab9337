"""The paper's local region model (its Fig. 1): CNN embeddings of RGB and depth, joined with the
target's polar coordinates, V(t-1) and R(t-1), into a stacked LSTM with a Gaussian policy head and a
value head. Work in progress: the network and the recurrent-rollout utilities are here and tested;
the PPO training loop, trained checkpoints and the `lstm_ppo` agent are not yet (issue 4)."""
