"""Model families, each implementing :class:`aqf.lqg.ParametrisedModel`.

``drcm4``: the 4dDRCM of the paper; ``drcm``: the same with K harmonics and an optional
drifting daily mean; ``prior``: its data-derived initial conditions and
search candidates.
"""

from .drcm import Drcm
from .drcm4 import Drcm4

__all__ = ["Drcm", "Drcm4"]
