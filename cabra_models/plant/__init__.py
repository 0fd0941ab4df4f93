"""The plant and its tasks: motornet's two-link, six-muscle arm (:mod:`~cabra_models.plant.arm`,
one compiled kernel a step with a hand-written reverse pass) and the ten-task suite of Lazzari et
al. (:mod:`~cabra_models.plant.tasks`). Nothing here knows the networks."""
