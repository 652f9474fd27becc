"""The agent: world-model learning, actor-critic learning in imagination, and acting."""

from .agent import Agent
from .config import AgentConfig

__all__ = ["Agent", "AgentConfig"]
