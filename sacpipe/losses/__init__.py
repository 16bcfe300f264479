"""SAC loss variants, one module each, chosen by the ``loss`` config group (``loss.name``).

Each loss is a TorchRL ``LossModule`` whose ``loss_*`` outputs sum to the objective, with
``alpha`` and ``entropy`` as detached diagnostics; :mod:`sacpipe.losses.registry` finds them.
"""

from sacpipe.losses.registry import LossEntry, losses, make_loss, make_policy

__all__ = ["LossEntry", "losses", "make_loss", "make_policy"]
