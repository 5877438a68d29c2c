"""GoFAR and its ablations (paper table 7 / figure 4) as configurations of one loss.

Every variant is the same :class:`~torchrl_gofar.objectives.GoFARLoss`; they
differ only in the options below:

================ =========================== ============== ===================
variant          reward ``("next","reward")`` goals          ``GoFARLoss`` options
================ =========================== ============== ===================
``gofar``        discriminator logit          kept (ratio 0) ``divergence="chi2_paper"``
``gofar_her``    discriminator logit          "future", 1.0  ``divergence="chi2_paper"``
``gofar_binary`` task reward (``{-1, 0}``)    kept (ratio 0) ``divergence="chi2_paper"``
``gofar_kl``     discriminator logit          kept (ratio 0) ``divergence="kl"``,
                                                             ``max_weight=10``
================ =========================== ============== ===================

``gofar_variant("gofar", divergence=name)`` gives GoFAR with any registered
f-divergence (:func:`~torchrl_gofar.divergences.available_divergences`).

Sources: GoFAR uses no relabeling and the discriminator reward of the current
achieved goal and the goal (public code); GoFAR (KL) clips its weights at 10
(public code), here the self-normalised ``exp(y) / E[exp y]`` of eq. 48 with
the stable log-mean-exp dual; ``divergence="kl_public"`` gives the public
code's unnormalised ``exp(y)`` and unshifted ``log(mean(exp(y)))``
(:class:`~torchrl_gofar.divergences.PublicKL`). The paper does not give GoFAR (HER)'s
relabel ratio; we use "future" goals with ratio 1.0 (the best rate of the
supervised baselines in table 4); override it with ``relabel_ratio=``.
"""

from __future__ import annotations

import copy
from typing import Any

from torchrl_gofar.divergences import get_divergence
from torchrl_gofar.objectives.gofar import GoFARLoss

__all__ = ["GOFAR_VARIANTS", "gofar_variant", "make_gofar_variant_loss"]

#: the configuration of each named variant (see the module docstring)
GOFAR_VARIANTS: dict[str, dict[str, Any]] = {
    "gofar": {
        "loss": {"divergence": "chi2_paper", "max_weight": None},
        "reward": "discriminator",
        "relabel": {"strategy": "future", "relabel_ratio": 0.0},
    },
    "gofar_her": {
        "loss": {"divergence": "chi2_paper", "max_weight": None},
        "reward": "discriminator",
        "relabel": {"strategy": "future", "relabel_ratio": 1.0},
    },
    "gofar_binary": {
        "loss": {"divergence": "chi2_paper", "max_weight": None},
        "reward": "task",
        "relabel": {"strategy": "future", "relabel_ratio": 0.0},
    },
    "gofar_kl": {
        "loss": {"divergence": "kl", "max_weight": 10.0},
        "reward": "discriminator",
        "relabel": {"strategy": "future", "relabel_ratio": 0.0},
    },
}


def gofar_variant(
    name: str = "gofar",
    *,
    divergence: str | None = None,
    relabel_ratio: float | None = None,
    max_weight: float | None = ...,  # type: ignore[assignment]
) -> dict[str, Any]:
    """The options of a GoFAR variant, as a fresh dict.

    Args:
        name (str): ``"gofar"``, ``"gofar_her"``, ``"gofar_binary"`` or ``"gofar_kl"``.

    Keyword Args:
        divergence (str, optional): replace the f-divergence by any registered
            name (checked against the registry).
        relabel_ratio (float, optional): replace the hindsight-relabel ratio.
        max_weight (float or None, optional): replace the weight clip.

    Returns:
        ``{"name", "loss": GoFARLoss kwargs, "reward": "discriminator" | "task",
        "relabel": HindsightRelabel kwargs (strategy, relabel_ratio),
        "train_discriminator": bool}``. ``reward == "task"`` means the batch's
        ``("next", "reward")`` stays the task reward; ``"discriminator"`` means
        it is overwritten by :class:`~torchrl_gofar.objectives.GoalDiscriminatorReward`.

    Examples:
        >>> from torchrl_gofar.objectives import gofar_variant
        >>> gofar_variant("gofar_kl")["loss"]
        {'divergence': 'kl', 'max_weight': 10.0}
        >>> v = gofar_variant("gofar", divergence="hellinger")
        >>> v["name"], v["loss"]["divergence"], v["reward"]
        ('gofar_hellinger', 'hellinger', 'discriminator')
        >>> gofar_variant("gofar_binary")["train_discriminator"]
        False
    """
    if name not in GOFAR_VARIANTS:
        raise ValueError(f"Unknown GoFAR variant {name!r}; choose from {sorted(GOFAR_VARIANTS)}.")
    config = copy.deepcopy(GOFAR_VARIANTS[name])
    config["name"] = name
    if divergence is not None:
        get_divergence(divergence)  # raises for an unregistered name
        config["loss"]["divergence"] = divergence
        if divergence != GOFAR_VARIANTS[name]["loss"]["divergence"]:
            config["name"] = f"{name}_{divergence}"
    if relabel_ratio is not None:
        if not 0.0 <= relabel_ratio <= 1.0:
            raise ValueError(f"relabel_ratio must lie in [0, 1], got {relabel_ratio}.")
        config["relabel"]["relabel_ratio"] = float(relabel_ratio)
    if max_weight is not ...:
        config["loss"]["max_weight"] = max_weight
    config["train_discriminator"] = config["reward"] == "discriminator"
    return config


def make_gofar_variant_loss(actor_network, value_network, variant: str | dict = "gofar", **kwargs):
    """A :class:`~torchrl_gofar.objectives.GoFARLoss` built from a variant's ``"loss"`` options.

    ``variant`` is a name (passed with ``kwargs`` to :func:`gofar_variant`)
    or a dict it returned.
    """
    config = gofar_variant(variant, **kwargs) if isinstance(variant, str) else variant
    return GoFARLoss(actor_network, value_network, **config["loss"])
