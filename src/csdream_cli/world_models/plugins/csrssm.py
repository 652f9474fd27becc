"""The ``csrssm`` plugin: the CsRSSM config and its ``PLUGIN`` (the model: :mod:`csdream_cli.world_models.csrssm`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ...registry import Variant, WorldModelPlugin
from ..config import WorldModelConfig
from ..lazy_factory import LazyWorldModelFactory


class CsRSSMConfig(WorldModelConfig):
    """CsRSSM world model (defaults: paper Table 1 for DMC, DreamerV3 size S elsewhere)."""

    variant: Literal["csdreamer", "no_mi", "no_cd"] = Field(
        "csdreamer",
        description="csdreamer: full CsRSSM; no_mi: without L_MI (and q_xi); "
        "no_cd: without conditional dependence (q(c|h^c,o), q(s|h^s,o), ELBO only)",
    )
    s_stoch: int = Field(32, ge=1, description="categorical latents of s_t (task-relevant)")
    s_classes: int = Field(32, ge=2, description="classes per latent of s_t")
    s_deter: int = Field(512, ge=1, description="GRU units of h^s_t")
    s_hidden: int = Field(512, ge=1, description="dense units of the s-branch")
    c_stoch: int = Field(32, ge=1, description="categorical latents of c_t (task-irrelevant; Atari 8, CARLA 16)")
    c_classes: int = Field(32, ge=2, description="classes per latent of c_t (Atari 8, CARLA 16)")
    c_deter: int = Field(512, ge=1, description="GRU units of h^c_t (Atari 128, CARLA 256)")
    c_hidden: int = Field(512, ge=1, description="dense units of the c-branch")
    beta_dyn_s: float = Field(0.5, ge=0.0, description="weight of L^s_dyn (Eq. 9)")
    beta_rep_s: float = Field(0.1, ge=0.0, description="weight of L^s_rep (Eq. 9)")
    beta_dyn_c: float = Field(0.5, ge=0.0, description="weight of L^c_dyn (Eq. 9)")
    beta_rep_c: float = Field(0.1, ge=0.0, description="weight of L^c_rep (Eq. 9)")
    lambda_mi: float = Field(
        1.0, ge=0.0, description="weight lambda of L_MI (Eq. 6; Hopper Hop+GB 10, CARLA/Atari 0.2); 0 = no q_xi"
    )
    mi_estimator: Literal["c_hidden", "own_trunk"] = Field(
        "c_hidden",
        description="q_xi (D.2): c_hidden: a linear layer on the detached c-posterior hidden features | "
        "own_trunk: its own Linear+LayerNorm+SiLU layer on sg(h^c, h^s, e_t), then the linear layer",
    )

    def unused_settings(self) -> dict[str, str]:
        """``lambda_mi`` (unless 0) and ``mi_estimator`` under ``no_mi``/``no_cd``: neither has L_MI (D.3)."""
        if self.variant == "csdreamer":
            return {}
        why = f"variant '{self.variant}' has no L_MI term (Appendix D.3), so λ is 0 and there is no q_xi"
        unused = {"mi_estimator": why}
        if self.lambda_mi != 0:
            unused["lambda_mi"] = why
        return unused


PLUGIN = WorldModelPlugin(
    name="csrssm",
    config=CsRSSMConfig,
    factory=LazyWorldModelFactory("csdream_cli.world_models.csrssm:factory"),
    description="Collider-structure RSSM (CsDreamer): task-relevant s and task-irrelevant c latents",
    # the paper's ablations (Sec. 5.3, App. D.3): w/o MI and w/o CD drop L_MI, so their λ is 0
    variants=(
        Variant("csdreamer", "CsDreamer", {"variant": "csdreamer"}, lambda_key="lambda_mi"),
        Variant("no_mi", "CsDreamer w/o MI", {"variant": "no_mi", "lambda_mi": 0.0}),
        Variant("no_cd", "CsDreamer w/o CD", {"variant": "no_cd", "lambda_mi": 0.0}),
    ),
    # the task-relevant branch is what a single-latent RSSM's sizes map onto
    size_keys={"stoch": "s_stoch", "classes": "s_classes", "deter": "s_deter", "hidden": "s_hidden",
               "beta_dyn": "beta_dyn_s", "beta_rep": "beta_rep_s"},
)
