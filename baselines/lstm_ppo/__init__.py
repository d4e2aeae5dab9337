"""The paper's local region model (its Fig. 1): CNN embeddings of RGB and depth, joined with the
target's polar coordinates, V(t-1) and R(t-1), into a stacked LSTM with a Gaussian policy head and a
value head, trained by recurrent PPO (`train.py`); `agent.py` runs the shipped models (`models/`)."""
