"""The replay role: stores transitions, samples batches by priority, rate-limits, logs and
snapshots."""
