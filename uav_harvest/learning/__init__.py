"""Learning (paper §IV–V): observations centred on the agent, the Q-networks, Double DQN, replay memories,
n-step returns, the learning config, checkpoints and weight averaging. numpy and torch."""
