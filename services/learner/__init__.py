"""The learner role: batches from the replay, the update (`common.learning`), priorities
back, weights broadcast."""
