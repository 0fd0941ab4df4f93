"""The networks: the rule-conditioned teacher RNN (:mod:`~cabra_models.networks.teacher`), the
CABRA student (:mod:`~cabra_models.networks.student`) with its segmentation
(:mod:`~cabra_models.networks.segmentation`), Logiaco et al.'s thalamocortical model
(:mod:`~cabra_models.networks.logiaco`), and the fused kernels their rollouts run on
(``_kernels``). Each model file holds its ``@dataclass`` config."""
