"""World models: DreamerV3's RSSM (``rssm``), the Collider-structure RSSM (``csrssm``), the
paper's baselines (``tia``, ``denoised_mdp``, ``iso_dream``) and the transformer models of
Appendix E.7 (``tssm``, ``cstssm``).

The interface every world model implements is documented in :mod:`.base` (:mod:`.elbo`,
:mod:`.filtering` and :mod:`.imagination` hold parts to build one from); the plugins are found
through the ``csdream.world_models`` entry points, which name the torch-free ``PLUGIN`` objects of
:mod:`.plugins` (``plugins.csrssm:PLUGIN``): validating a config imports no torch, and the model
module is imported when a model is built. Every name here is imported lazily (PEP 562), so
importing this package imports no torch and selecting one world model never imports the other.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .base import TERMINAL_KEY, AuxiliaryUpdate, Batch, Noise, WorldModel, action_spec
    from .branch import LatentBranch, State
    from .config import WorldModelConfig
    from .csrssm import CsRSSMWorldModel
    from .plugins.csrssm import CsRSSMConfig
    from .plugins.rssm import RSSMConfig
    from .rssm import RSSMWorldModel

#: name -> the module (under this package) that defines it
_LAZY = {
    "TERMINAL_KEY": "base", "AuxiliaryUpdate": "base", "Batch": "base", "Noise": "base", "WorldModel": "base",
    "action_spec": "base", "LatentBranch": "branch", "State": "branch", "WorldModelConfig": "config",
    "CsRSSMConfig": "plugins.csrssm", "CsRSSMWorldModel": "csrssm", "RSSMConfig": "plugins.rssm",
    "RSSMWorldModel": "rssm",
}

__all__ = [
    "TERMINAL_KEY",
    "AuxiliaryUpdate",
    "Batch",
    "CsRSSMConfig",
    "CsRSSMWorldModel",
    "LatentBranch",
    "Noise",
    "RSSMConfig",
    "RSSMWorldModel",
    "State",
    "WorldModel",
    "WorldModelConfig",
    "action_spec",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
