"""csdream: CsDreamer (Collider-structure RSSM on DreamerV3) for pixels full of distractors."""

__version__ = "0.1.0"
