"""Evaluation: closed-loop rollouts of a policy in vectorised simulator envs, and the statistics of their outcomes."""
