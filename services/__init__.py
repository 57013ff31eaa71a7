"""The services: one package per role (actor, replay, learner, evaluator, report), the
launcher, the benchmarks and the command line."""
