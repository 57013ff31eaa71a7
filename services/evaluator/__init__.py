"""The evaluator role: greedy episodes on the evaluation maps with the newest broadcast
weights."""
