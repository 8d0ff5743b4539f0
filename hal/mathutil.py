"""Small math helpers shared by every floor (controllers, safety reactions, the runner).

Imports nothing else from the project.
"""

from __future__ import annotations


def smoothstep(x: float) -> float:
    """Quintic 0 -> 1 blend with zero velocity and acceleration at both ends.

    Args:
        x: blend phase, clamped to [0, 1] (e.g. elapsed time / blend duration).

    Returns:
        The blend weight in [0, 1]: 0 at x <= 0, 1 at x >= 1, 0.5 at x = 0.5.
    """
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
