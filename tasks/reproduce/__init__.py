"""``equicycle reproduce``: the dissertation's tables and figures regenerated beside the paper's numbers."""

from tasks.reproduce.step import ReproduceResult, reproduce

__all__ = ["ReproduceResult", "reproduce"]
