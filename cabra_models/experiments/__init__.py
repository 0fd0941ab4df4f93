"""Experiments run on trained networks: closed-loop rollouts as labelled data and demonstrations
(:mod:`~cabra_models.experiments.rollout`), held-out evaluation, ranks and forced codes
(:mod:`~cabra_models.experiments.evaluate`), and compositional transfer
(:mod:`~cabra_models.experiments.transfer`)."""
