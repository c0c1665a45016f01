from softac.train.loop import Results, train

__all__ = ["Results", "train"]
