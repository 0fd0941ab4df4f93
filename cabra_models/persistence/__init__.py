"""What lasts on disk: training checkpoints and shipped model folders
(:mod:`~cabra_models.persistence.checkpoint`, atomic writes and checksums), teacher
demonstrations (:mod:`~cabra_models.persistence.demonstrations`) and the model zoo that loads
the shipped models (:mod:`~cabra_models.persistence.zoo`, the one place that knows ``data/``)."""
