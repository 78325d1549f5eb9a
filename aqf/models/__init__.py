"""Model families, each implementing :class:`aqf.lqg.ParametrisedModel`.

``drcm4``: the 4dDRCM of the paper; ``prior``: its data-derived initial conditions and
search candidates.
"""

from .drcm4 import Drcm4

__all__ = ["Drcm4"]
