"""Background distractors: sources of frames that replace a simulator's background.

The contract is in :mod:`.base`; each plugin (``none``, ``synthetic``, ``kinetics``, ``davis``,
``noise``) is one module registered through the ``csdream.distractors`` entry points. Importing a
plugin module is cheap: OpenCV is imported when a video is first decoded.
"""

from .base import BackgroundConfig, BackgroundSource

__all__ = ["BackgroundConfig", "BackgroundSource"]
