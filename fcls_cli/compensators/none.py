"""``none``: the PI loop alone, every report's baseline."""

from numba import njit

from fcls_cli.compensators.base import COMP_SIG, Compensator


@njit(COMP_SIG, cache=True)
def none_kernel(p, s, inp, tr):
    """``u_comp = 0``."""
    return 0.0


class NoCompensator(Compensator):
    """The PI loop alone."""

    name = "none"
    family = "baseline"
    doc = "the PI loop alone (u_comp = 0)"
    kernel = staticmethod(none_kernel)
