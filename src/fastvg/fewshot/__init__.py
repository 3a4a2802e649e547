"""Few-shot heads over cached features: Matching Networks and baselines, online and episodic training."""

from fastvg.fewshot.base import Head, available_heads, create_head, register_head

__all__ = ["Head", "available_heads", "create_head", "register_head"]
