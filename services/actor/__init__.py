"""The actor role: particles simulated with epsilon-greedy policies, their transitions
streamed to the replay."""
