from softac.nets.encoders import FlatEncoder, make_encoder, mlp
from softac.nets.heads import DeterministicActor, QEnsemble, SquashedGaussianActor

__all__ = ["FlatEncoder", "make_encoder", "mlp", "QEnsemble", "SquashedGaussianActor", "DeterministicActor"]
