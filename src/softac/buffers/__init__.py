from softac.buffers.replay import Batch, ReplayBuffer

__all__ = ["Batch", "ReplayBuffer"]
