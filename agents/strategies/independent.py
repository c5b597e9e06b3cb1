"""Independent agents: each optimises its own cost J_q (Eq. 11); estimates are still fused."""

from __future__ import annotations

from agents.strategies.base import Solo

__all__ = ["Independent"]


class Independent(Solo):
    """One round; nobody plans against anybody; no plans are sent (coupling ``individual``)."""

    name = "independent"
