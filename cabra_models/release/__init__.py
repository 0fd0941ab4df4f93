"""Release: exporting a training checkpoint to a shipped model folder
(:mod:`~cabra_models.release.ship`) with its model card (:mod:`~cabra_models.release.model_card`)."""
