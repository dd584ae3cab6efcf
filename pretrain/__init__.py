"""The TCRL pretraining pipeline: replay buffer, agent, trainer and CLI that produce checkpoints."""
