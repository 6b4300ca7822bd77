"""Q-learning agent of the paper (state, reward, epsilon-greedy Q-learning, baseline policies) and the
shared science core."""
