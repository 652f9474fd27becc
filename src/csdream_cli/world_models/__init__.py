"""World models: DreamerV3's RSSM (``rssm``) and the Collider-structure RSSM (``csrssm``).

The interface every world model implements is documented in :mod:`.base`; the plugins are found
through the ``csdream.world_models`` entry points (``rssm:PLUGIN``, ``csrssm:PLUGIN``).
"""

from .base import Batch, WorldModel, WorldModelConfig, action_spec
from .branch import LatentBranch, State
from .csrssm import CsRSSMConfig, CsRSSMWorldModel
from .rssm import RSSMConfig, RSSMWorldModel

__all__ = [
    "Batch",
    "CsRSSMConfig",
    "CsRSSMWorldModel",
    "LatentBranch",
    "RSSMConfig",
    "RSSMWorldModel",
    "State",
    "WorldModel",
    "WorldModelConfig",
    "action_spec",
]
