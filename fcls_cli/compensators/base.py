"""The one compensator interface.

Every compensator is a small class with a compiled *kernel* of one fixed
signature, so the 1 kHz loop calls any of them through the same function
pointer and does not know which one it runs::

    u_comp = kernel(p, s, inp, tr)

- ``p``: float64 parameter vector (built once by :meth:`Compensator.pack`),
- ``s``: float64 state vector, updated in place (causal: the kernel first
  computes ``u_comp`` from what sample k shows, then updates its state),
- ``inp``: what the rig's software saw at sample k, indexed by ``IN_*``
  (``t, v_ref, x_ref, a_ref, x_m, v_m, u_fb, dt, open``); with ``open = 1`` (open-loop
  estimation on a log) ``inp[IN_UFB]`` is the *applied* control, and an adaptive law
  takes its feedback part as that minus its own output (:func:`feedback_part`),
- ``tr``: the row of estimates to trace at this sample (``trace`` names).

The kernel returns ``u_comp`` in V.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from fcls_cli.schema import Param, defaults

COMP_SIG = types.float64(types.float64[:], types.float64[:], types.float64[:],
                         types.float64[:])
COMP_FT = types.FunctionType(COMP_SIG)

IN_T, IN_VREF, IN_XREF, IN_AREF, IN_XM, IN_VM, IN_UFB, IN_DT, IN_OPEN = range(9)
N_IN = 9


@njit(cache=True)
def feedback_part(inp, u_own):
    """The PI's share ``w - f(v, a_hat)`` that the update laws learn from.

    Closed loop: ``u_fb`` itself. Open loop on a log (the compensator's output was
    not applied): the logged control minus the compensator's own output, which is
    what the PI would have had to supply had the compensator been running.
    """
    if inp[IN_OPEN] != 0.0:
        return inp[IN_UFB] - u_own
    return inp[IN_UFB]


class Compensator:
    """Base class of every compensator.

    Parameters
    ----------
    values : dict
        Validated ``[compensator]`` section (``name`` plus this class's keys).
    plant : dict
        The ``[plant]`` section of the run (nominal parameters for model-based
        compensators, and ``b = Km / J``).
    dt : float
        Loop sample time in s.
    period : float or None
        Reference motion period in s (learning compensators learn per period).
    """

    name = ""
    family = ""  # "baseline", "model", "adaptive" or "learning"
    doc = ""
    params: tuple[Param, ...] = ()
    trace: tuple[tuple[str, str], ...] = ()  # (name, units) of each traced estimate
    kernel = None

    def __init__(self, values, plant, dt, period=None):
        self.values = dict(values)
        self.plant = plant
        self.dt = dt
        self.period = period

    @classmethod
    def defaults(cls):
        """Default values of this compensator's keys."""
        return defaults(cls.params)

    def pack(self):
        """Return ``(p, s)``: the parameter and initial state vectors."""
        return np.zeros(1), np.zeros(1)

    def final_state(self, s):
        """The state to save in the log's ``/compensator`` group (name -> array)."""
        return {}

    def load_state(self, state):
        """Continue from a saved state (for example learned weights)."""
        return None

    def step(self, p, s, inp, tr):
        """Call the kernel from Python (tests, open-loop estimation)."""
        return self.kernel(p, s, inp, tr)
